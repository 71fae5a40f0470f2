#!/usr/bin/env python3
"""`anchordist export onnx` checked with ONNX Runtime (called by .ci/onnx).

    python .ci/onnx_check.py ANCHORDIST_BINARY WORK_DIR

For the committed models and two made here (width 1/8 with YOLOv2's passthrough, its reorg in
Darknet's order and as space-to-depth, two classes, trained a few steps so that batch norm has
statistics): exports each, runs `onnx.checker.check_model`, and compares ONNX Runtime's `pred`
on our exact network input (`detect --raw-out`) with ours, within 1e-4 (and 1e-4 of the largest
value when that is below 1), on a synthetic frame and
on a real KITTI frame (../shared/data/kitti, skipped with a message when absent). Then checks
examples/onnx/detect.py: its resize against our network input, its decoding of our `pred`
against `detect --json`.
"""

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

ROOT = Path(__file__).resolve().parent.parent
sys.dont_write_bytecode = True  # no __pycache__ in the clone
sys.path.insert(0, str(ROOT / "examples" / "onnx"))
import detect as reference  # noqa: E402  (examples/onnx/detect.py)

TOLERANCE = 1e-4


def run(*args):
    return subprocess.run([str(a) for a in args], check=True, capture_output=True, text=True).stdout


def read_safetensors(path):
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        assert t["dtype"] == "F32", t
        lo, hi = t["data_offsets"]
        out[name] = np.frombuffer(data[8 + n + lo:8 + n + hi], np.float32).reshape(t["shape"])
    return out


# Every layer kind and option the cfg parser reads, in a detector (k = 5, two classes): convs
# with and without batch norm, strided, with Darknet's pad flag and explicit padding, leaky and
# linear; max pools 2/2, 2/1 ("same") and 3/2; routes of one and two layers, relative and
# absolute; both reorgs in a row.
EVERY_KIND = """[net]
width=128
height=64
channels=3

[convolutional]
filters=8
size=3
pad=1
batch_normalize=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
filters=16
size=3
stride=2
padding=1
batch_normalize=1
activation=leaky

[maxpool]
size=2
stride=1

[convolutional]
filters=16
size=1
activation=leaky

[maxpool]
size=3
stride=2

[convolutional]
filters=32
size=3
pad=1
batch_normalize=1
activation=leaky

[route]
layers=-1

[convolutional]
filters=32
size=3
stride=2
padding=1
batch_normalize=1
activation=leaky

[maxpool]
size=2
stride=2

[route]
layers=6

[reorg]
stride=2
kind=space_to_depth

[reorg]
stride=2

[route]
layers=-1,9

[convolutional]
filters=24
size=1
batch_normalize=1
activation=linear

[convolutional]
filters={head_filters}
size=1
activation=linear

"""


def make_models(binary, work):
    """The passthrough models (each reorg kind) and one of every layer kind, trained a few
    steps so that batch norm has statistics."""
    cfg = work / "passthrough.cfg"
    run(binary, "config", "--anchors", ROOT / "models" / "synth-car-k5-squared-anchors.json",
        "--mult", "0.125", "--width", "192", "--height", "96", "--passthrough",
        "--classes", "Car,Pedestrian", "--out", cfg)
    text = cfg.read_text()
    assert "[reorg]\n" in text, "the passthrough config has a reorg"
    s2d_cfg = work / "passthrough-s2d.cfg"
    s2d_cfg.write_text(text.replace("[reorg]\n", "[reorg]\nkind=space_to_depth\n"))
    every_kind = work / "every-kind.cfg"
    head = text[text.index("[anchor_distance]"):]
    # k (6 + C) for k = 5 and two classes, and k log-variances with distance uncertainty.
    head_filters = 5 * 8 + (5 if "distance_uncertainty=1" in head else 0)
    every_kind.write_text(EVERY_KIND.format(head_filters=head_filters) + head)
    models = []
    for label, config in [("Darknet reorg", cfg), ("space_to_depth reorg", s2d_cfg),
                          ("every layer option", every_kind)]:
        out = work / config.stem
        run(binary, "train", "--data", work / "synth", "--config", config, "--out", out,
            "--epochs", "2", "--batch", "2", "--lr", "1e-3", "--warmup", "0", "--threads", "2")
        models.append((f"{config.stem}.adw ({label})", out / "model.adw"))
    return models


def main(binary, work):
    binary, work = Path(binary).resolve(), Path(work).resolve()
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    run(binary, "synth", "--out", work / "synth", "--frames", "4", "--seed", "7")
    frames = [("synthetic 000000", work / "synth" / "training" / "image_2" / "000000.png",
               work / "synth" / "training" / "calib" / "000000.txt")]
    kitti = ROOT.parent / "shared" / "data" / "kitti" / "training"
    if (kitti / "image_2" / "000000.png").exists():
        frames.append(("KITTI 000000", kitti / "image_2" / "000000.png",
                       kitti / "calib" / "000000.txt"))
    else:
        print(f"skipped the real frame: {kitti}/image_2/000000.png is absent")
    models = [(p.name, p) for p in sorted((ROOT / "models").glob("*.adw"))]
    models += make_models(binary, work)
    failures = []
    print(f"{'model':<48} {'frame':<18} {'max |ours - ORT|':>16} {'max |pred|':>10}")
    for label, weights in models:
        out = work / (weights.parent.name + "-" + weights.stem + ".onnx")
        run(binary, "export", "onnx", "--weights", weights, "--out", out)
        proto = onnx.load(str(out))
        onnx.checker.check_model(proto, full_check=True)
        assert proto.opset_import[0].version == 17
        assert [i.name for i in proto.graph.input] == ["input"]
        assert [o.name for o in proto.graph.output] == ["pred"]
        assert "BatchNormalization" not in {n.op_type for n in proto.graph.node}
        session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        head = json.loads(session.get_modelmeta().custom_metadata_map["anchordist.head"])
        for frame, image, calib in frames:
            raw = out.with_suffix("") / frame.split()[0]
            report = run(binary, "detect", "--weights", weights, "--image", image, "--calib",
                         calib, "--raw-out", raw, "--json", "--score-threshold", "0.3",
                         "--threads", "2")
            ours = read_safetensors(raw / (image.stem + ".safetensors"))
            (pred,) = session.run(["pred"], {"input": ours["input"]})
            diff = float(np.abs(pred - ours["pred"]).max())
            largest = float(np.abs(ours["pred"]).max())
            print(f"{label:<48} {frame:<18} {diff:>16.3e} {largest:>10.3f}")
            # Absolute, and relative to the largest value for outputs below 1 (the briefly
            # trained models' are small, and a misordered reorg moves them by far more than the
            # tolerance: README's "Deploying elsewhere" has the figures).
            if not diff <= TOLERANCE * min(1.0, largest):
                failures.append(f"{label} on {frame}: {diff:.3e} > {TOLERANCE} x min(1, {largest})")
            check_reference(ours, head, image, calib, json.loads(report), failures, label, frame)
    check_classifier(binary, work, failures)
    if failures:
        print("FAILED:\n  " + "\n  ".join(failures))
        sys.exit(1)
    print(f"ONNX export: {len(models)} models x {len(frames)} frames within {TOLERANCE} of ours")


CLASSIFIER = """[net]
width=64
height=64
channels=3

[convolutional]
filters=8
size=3
pad=1
batch_normalize=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
filters=10
size=1
activation=linear

[avgpool]

[softmax]
"""


def check_classifier(binary, work, failures):
    """The classifier's layers (`[avgpool]`, `[softmax]`), which no detector has: a model
    imported from Darknet weights made here, exported; ONNX Runtime's `pred` must be the
    softmax over channels of the plane means of the graph's value before them."""
    cfg = work / "classifier.cfg"
    cfg.write_text(CLASSIFIER)
    rng = np.random.default_rng(0)
    floats = []
    for filters, inputs, size, batch_norm in [(8, 3, 3, True), (10, 8, 1, False)]:
        floats.append(rng.normal(0, 0.1, filters))  # bias, or batch norm's beta
        if batch_norm:
            floats += [rng.uniform(0.5, 1.5, filters), rng.normal(0, 0.1, filters),
                       rng.uniform(0.5, 2.0, filters)]  # gamma, running mean and variance
        floats.append(rng.normal(0, (2 / (inputs * size * size)) ** 0.5, filters * inputs * size * size))
    weights = work / "classifier.weights"
    weights.write_bytes(struct.pack("<iiiQ", 0, 2, 0, 0)
                        + np.concatenate(floats).astype("<f4").tobytes())
    model = work / "classifier.adw"
    run(binary, "import", "darknet", "--config", cfg, "--weights", weights, "--out", model)
    out = work / "classifier.onnx"
    run(binary, "export", "onnx", "--weights", model, "--out", out)
    proto = onnx.load(str(out))
    onnx.checker.check_model(proto, full_check=True)
    pool = next(n for n in proto.graph.node if n.op_type == "GlobalAveragePool")
    assert [n.op_type for n in proto.graph.node][-1] == "Softmax"
    proto.graph.output.append(onnx.helper.make_tensor_value_info(pool.input[0], onnx.TensorProto.FLOAT, None))
    session = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    x = rng.uniform(0, 1, (1, 3, 64, 64)).astype(np.float32)
    pred, before = session.run(["pred", pool.input[0]], {"input": x})
    means = before.astype(np.float64).mean(axis=(2, 3), keepdims=True)
    want = np.exp(means - means.max(axis=1, keepdims=True))
    want /= want.sum(axis=1, keepdims=True)
    diff = float(np.abs(pred - want).max())
    print(f"{'classifier (avgpool, softmax)':<48} {'random input':<18} {diff:>16.3e} {float(pred.max()):>10.3f}")
    if pred.shape != (1, 10, 1, 1) or not diff <= 1e-6:
        failures.append(f"classifier: pred {pred.shape} is {diff:.3e} off softmax(mean(x))")


def camera_of(calib):
    for line in Path(calib).read_text().splitlines():
        if line.startswith("P2:"):
            p = [float(v) for v in line.split()[1:]]
            return p[0], p[5], p[2], p[6]
    raise ValueError(f"{calib}: no P2")


def check_reference(ours, head, image, calib, report, failures, label, frame):
    """examples/onnx/detect.py against the engine: its resize against our network input, its
    decoding of our `pred` against `detect --json`."""
    rgb = reference.read_image(image)
    _, _, height, width = ours["input"].shape
    resized = float(np.abs(reference.resize(rgb, width, height) - ours["input"]).max())
    if not resized <= 1e-4:
        failures.append(f"{label} on {frame}: detect.py's resize is {resized:.3e} off ours")
    camera = camera_of(calib)
    decoded = [reference.to_camera(d, head, rgb.shape[1], rgb.shape[0], camera)
               for d in reference.decode(ours["pred"], head, 0.3, 0.45)]
    want = report["detections"]
    if len(decoded) != len(want):
        failures.append(f"{label} on {frame}: detect.py found {len(decoded)}, ours {len(want)}")
        return
    for got, w in zip(decoded, want):
        if (got["distance_sigma"] is None) != (w.get("distance_sigma") is None):
            failures.append(f"{label} on {frame}: detect.py's sigma {got['distance_sigma']}, "
                            f"ours {w.get('distance_sigma')}")
            return
        sigma = lambda d: [] if d.get("distance_sigma") is None else [d["distance_sigma"]]
        values = lambda d: [d["score"], d["distance"], *sigma(d), *d["bbox"], *d["position"]]
        off = max(abs(a - b) for a, b in zip(values(got), values(w)))
        if got["class"] != w["class"] or not off <= 1e-6 * max(1.0, *map(abs, values(w))):
            failures.append(f"{label} on {frame}: detect.py decoded {got}, ours {w}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(*sys.argv[1:])
