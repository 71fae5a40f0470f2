"""Fixtures of the twin's tests: the anchordist binary, synthetic frames, configurations and
models, and the comparison of a Rust ``debug dump`` with the twin's own computation."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.dirname(HERE))

from anchordist_torch import data, loss, network, weights  # noqa: E402

# Frames a third of KITTI's size, resized to a 320x128 input (10x4 cells): both filter
# directions (shrink across, enlarge down) are exercised.
FRAME_SIZE = (414, 125)
INPUT_SIZE = (320, 128)
FRAMES = 4

TOLERANCES = {
    "images": 0.0,  # same filter, same f32 sums: bit for bit
    "inference_output": 1e-5,  # of the largest value
    # The training forward (batch statistics) amplifies f32 rounding: each implementation is
    # itself that far from an f64 computation (``engine_vs_f64``; python/README.md).
    "output": 5e-5,
    "layers": 5e-5,  # every layer's output of the training forward, of its largest value
    "terms": 1e-5,  # relative, each term
    "output_grad": 1e-5,  # of the largest value
    "gradients": 1e-4,  # of each parameter's largest value
    "running": 1e-5,  # of each statistic's largest value
}


def binary() -> str:
    """The release binary: $ANCHORDIST_BIN, else target/release under $CARGO_TARGET_DIR or
    the repository."""
    if os.environ.get("ANCHORDIST_BIN"):
        return os.environ["ANCHORDIST_BIN"]
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
    path = os.path.join(target, "release", "anchordist")
    if not os.path.exists(path):
        raise RuntimeError(f"{path} is missing: run `cargo build --release` or set ANCHORDIST_BIN")
    return path


def run(*args, cwd=None) -> str:
    result = subprocess.run(
        [binary(), "--threads", "1", *map(str, args)], cwd=cwd, capture_output=True, text=True
    )
    if result.returncode != 0:
        raise RuntimeError(f"anchordist {' '.join(map(str, args))}: {result.stderr}{result.stdout}")
    return result.stdout


class Workspace:
    """A temporary folder with synthetic frames; removed by :meth:`close`."""

    def __init__(self, frames=FRAMES, seed=3, size=FRAME_SIZE, focal_scale=1.0):
        self.root = tempfile.mkdtemp(prefix="anchordist-twin-")
        self.data = os.path.join(self.root, "data")
        run("synth", "--out", self.data, "--frames", frames, "--seed", seed,
            "--width", size[0], "--height", size[1], "--focal-scale", focal_scale)

    def path(self, name):
        return os.path.join(self.root, name)

    def config(self, fmt="log", k=3, passthrough=False, variant="anchor-distance",
               classes="Car", mult=0.125, size=INPUT_SIZE, uncertainty=True) -> str:
        """Writes anchors and a detector cfg with `anchordist anchors` and `config`."""
        name = (f"{fmt}-k{k}-{variant}-{classes.replace(',', '_')}-{int(passthrough)}"
                f"-{int(uncertainty)}-{size[0]}x{size[1]}")
        anchors = self.path(f"{name}.anchors.json")
        if not os.path.exists(anchors):
            run("anchors", "--data", self.data, "--k", k, "--format", fmt, "--out", anchors)
        cfg = self.path(f"{name}.cfg")
        args = ["config", "--anchors", anchors, "--mult", mult, "--width", size[0],
                "--height", size[1], "--variant", variant, "--classes", classes, "--out", cfg]
        if passthrough:
            args.append("--passthrough")
        if not uncertainty:
            args.append("--no-distance-uncertainty")
        run(*args)
        return cfg

    def close(self):
        shutil.rmtree(self.root, ignore_errors=True)


def random_model(cfg_path: str, seed: int) -> network.Network:
    """A twin network of the cfg with random weights and non-trivial batch norms, its last
    convolution at full gain so that every predictor's outputs spread."""
    from anchordist_torch import cfg as cfgmod

    with open(cfg_path, encoding="utf-8") as f:
        net = network.Network(cfgmod.parse(f.read()))
    network.initialise(net, seed, output_gain=1.0)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, network.BatchNorm):
                shape = m.weight.shape
                m.weight.copy_(1 + 0.2 * torch.randn(shape, generator=g))
                m.bias.copy_(0.1 * torch.randn(shape, generator=g))
                m.running_mean.copy_(0.1 * torch.randn(shape, generator=g))
                m.running_var.copy_(1 + 0.5 * torch.rand(shape, generator=g))
    return net


def rust_dump(ws: Workspace, net: network.Network, name: str, frames=FRAMES, augment_seed=None,
              augment_args=()):
    """Exports the twin's model, imports it with anchordist (no --config: the metadata's),
    and dumps a step on the first frames, augmented from ``augment_seed`` (with the dump's
    ``augment_args``, e.g. ``--flip 0.5``) if given. Returns (tensors, metadata)."""
    st, adw, dump = ws.path(f"{name}.safetensors"), ws.path(f"{name}.adw"), ws.path(f"{name}.dump")
    weights.export(net, st)
    run("import", "safetensors", "--weights", st, "--out", adw, "--force")
    extra = [] if augment_seed is None else ["--augment-seed", augment_seed, *augment_args]
    run("debug", "dump", "--weights", adw, "--data", ws.data, "--frames", frames,
        "--out", dump, "--force", *extra)
    return weights.read(dump)


def _layer_outputs(net, images):
    """Every layer's output of a training forward (statistics restored after)."""
    outputs = []
    hooks = [layer.register_forward_hook(lambda m, i, o: outputs.append(o.detach()))
             for layer in net.layers]
    saved = {k: v.clone() for k, v in net.state_dict().items()}
    try:
        with torch.no_grad():
            net(images)
    finally:
        for h in hooks:
            h.remove()
        net.load_state_dict(saved)
    return outputs


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    scale = b.abs().max().item()
    diff = (a.double() - b.double()).abs().max().item()
    return diff / scale if scale > 0 else diff


def compare(net: network.Network, dump, ws: Workspace, loss_weights=None, dataset=None) -> dict:
    """The twin's step on the dump's frames against the dump: the largest error of each
    quantity (see :data:`TOLERANCES`). ``net`` must hold the weights the dump was made with;
    it is left in training mode with its statistics moved by one forward."""
    tensors, meta = dump
    head = net.config.head
    frames = json.loads(meta["frames"])
    ds = dataset or data.KittiDataset(ws.data, head, net.config.width, net.config.height)
    samples = [ds.sample(ds.frames.index(f)) for f in frames]
    images, truth = data.collate(samples)
    errors = {"images": (images - tensors["images"]).abs().max().item()}
    net.eval()
    with torch.no_grad():
        errors["inference_output"] = _rel(net(images), tensors["inference_output"])
    net.train()
    net.zero_grad()
    y = net(images)
    errors["output"] = _rel(y.detach(), tensors["output"])
    exact = copy.deepcopy(net).double()
    with torch.no_grad():
        errors["engine_vs_f64"] = _rel(tensors["output"], exact(images.double()))
    errors["running"] = max(
        _rel(t, tensors[f"running.{name}"])
        for name, t in net.named_engine_tensors()
        if ".running_" in name
    )
    # The loss on the engine's own output, so that the terms are compared alone.
    theirs_y = tensors["output"].clone().requires_grad_(True)
    terms = loss.head_loss(theirs_y, truth, head, loss_weights)
    terms.total.backward()
    errors["output_grad"] = _rel(theirs_y.grad, tensors["output_grad"])
    rust_terms = json.loads(meta["terms"])
    mine = terms.as_floats()
    worst = 0.0
    for key in ("bbox", "distance", "objectness", "no_objectness", "class", "uncertainty"):
        ref = rust_terms[key]
        err = abs(mine[key] - ref) / abs(ref) if ref != 0 else abs(mine[key])
        worst = max(worst, err)
    errors["terms"] = worst
    errors["counts"] = (mine["assigned"], mine["conflicts"]) != (
        rust_terms["assigned"], rust_terms["conflicts"],
    )
    # The network's backward alone, from the engine's loss gradient (compared above), with
    # the engine's leaky slopes and max-pool positions (see Network.forward): otherwise one
    # value within rounding of a kink, or one box at the ignore IoU, moves a whole gradient.
    decisions = [tensors[f"layer.{i}"] for i in range(len(net.layers))]
    errors["layers"] = max(_rel(a, b) for a, b in zip(_layer_outputs(net, images), decisions))
    net.zero_grad()
    net(images, decided_by=decisions).backward(tensors["output_grad"])
    errors["gradients"] = max(
        _rel(p.grad, tensors[f"grad.{name}"]) for name, p in net.named_engine_tensors(True)
    )
    errors["loss"] = rust_terms["total"]
    errors["assigned"] = rust_terms["assigned"]
    return errors


def within(errors: dict) -> list:
    """The quantities past their tolerance (empty: parity)."""
    bad = [k for k, tol in TOLERANCES.items() if not errors[k] <= tol]
    if errors["counts"]:
        bad.append("counts")
    return bad


def report(name: str, errors: dict):
    """Prints the figures, and appends them to $ANCHORDIST_PARITY_REPORT if set."""
    line = {"case": name, **{k: errors[k] for k in TOLERANCES},
            "engine_vs_f64": errors["engine_vs_f64"], "loss": errors["loss"],
            "assigned": errors["assigned"]}
    record(line)


def record(line: dict):
    """Prints a line of figures, and appends it to $ANCHORDIST_PARITY_REPORT if set."""
    print(json.dumps(line), file=sys.stderr)
    path = os.environ.get("ANCHORDIST_PARITY_REPORT")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line) + "\n")
