#!/usr/bin/env python3
"""Reference decoder of `anchordist export onnx`'s graph, in numpy, run by ONNX Runtime.

    python examples/onnx/detect.py MODEL.onnx IMAGE.ppm FX FY CX CY [--score 0.5] [--nms 0.45]

IMAGE is a binary PPM (P6), or any image Pillow reads if it is installed. Prints one line per
detection, as `anchordist detect` does. The functions (`resize`, `decode`, `to_camera`) are
what another runtime (TensorRT, a robot's C++) must do around the graph:

- input: the image resized to the model's input by a separable triangle filter (`resize`),
  planar RGB scaled to [0, 1], shape [1, 3, H, W];
- pred: [1, k (6 + C), H / 32, W / 32]; predictor p of grid cell (row i, column j) holds
  t = pred[0, p (6 + C) : (p + 1) (6 + C), i, j] = [tx, ty, tw, th, td, to, class logits...];
  a model with distance uncertainty has k more channels, ts = pred[0, k (6 + C) + p, i, j],
  predictor p's distance log-variance;
- box centre ((j + sigmoid(tx)) / gw, (i + sigmoid(ty)) / gh), size prior_box[p] * exp(tw, th)
  relative to the image; distance distance_prior[p] * exp(td); score sigmoid(to) times the
  largest class softmax probability (1 for a single class); the distance's standard deviation
  distance exp(ts / 2) (ts clamped to [-20, 20]); then greedy NMS per class;
- with a canonical camera (`reference_focal`), distances and sigmas are divided by reference_focal /
  (fy / image height); the 3D position lies on the ray through the box centre.

The model's metadata (`anchordist.head`, JSON) holds the prior boxes, distance priors, classes,
class heights, canonical camera and distance definition.
"""

import json
import math
import sys

import numpy as np


def triangle_weights(src, dst):
    """Rows of the dst x src matrix of anchordist's triangle filter (src/data/resize.rs)."""
    scale = dst / src
    radius = max(1.0 / scale, 1.0)
    weights = np.zeros((dst, src), dtype=np.float64)
    for i in range(dst):
        centre = (i + 0.5) / scale - 0.5
        lo = max(int(math.floor(centre - radius)) + 1, 0)
        hi = min(int(math.ceil(centre + radius)) - 1, src - 1)
        for j in range(lo, max(hi, lo) + 1):
            weights[i, j] = max(1.0 - abs(j - centre) / radius, 0.0)
        total = weights[i].sum()
        if total > 0:
            weights[i] /= total
        else:
            weights[i, lo] = 1.0
    return weights


def resize(rgb, width, height):
    """[height, width, 3] uint8 RGB -> the graph's input, [1, 3, H, W] float32 in [0, 1]."""
    wy = triangle_weights(rgb.shape[0], height)
    wx = triangle_weights(rgb.shape[1], width)
    planes = [wy @ rgb[:, :, c].astype(np.float64) @ wx.T for c in range(3)]
    x = np.clip(np.stack(planes) / 255.0, 0.0, 1.0)
    return x[None].astype(np.float32)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def iou(a, b):
    """IoU of two (cx, cy, w, h) boxes."""
    ix = max(0.0, min(a[0] + a[2] / 2, b[0] + b[2] / 2) - max(a[0] - a[2] / 2, b[0] - b[2] / 2))
    iy = max(0.0, min(a[1] + a[3] / 2, b[1] + b[3] / 2) - max(a[1] - a[3] / 2, b[1] - b[3] / 2))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def decode(pred, head, score_threshold=0.5, nms_iou=0.45):
    """Predictions of `pred` ([1, k (6 + C), gh, gw]) scoring at least `score_threshold`,
    after greedy per-class NMS, best first: dicts of cell (i, j, p), box (cx, cy, w, h relative
    to the image), distance and its sigma (None without log-variances; both in the canonical
    camera), class and score."""
    k, per = head["predictors"], head["values_per_predictor"]
    log_variances = head.get("log_variance_channels", [])
    _, channels, gh, gw = pred.shape
    assert channels == k * per + len(log_variances), (channels, k, per, log_variances)
    t = pred[0, :k * per].astype(np.float64).reshape(k, per, gh, gw)
    clamp = lambda v: np.clip(v, -20.0, 20.0)
    priors = np.array(head["prior_boxes"], dtype=np.float64)
    distance_priors = np.array(head["distance_priors"], dtype=np.float64)
    cx = (np.arange(gw)[None, None, :] + sigmoid(t[:, 0])) / gw
    cy = (np.arange(gh)[None, :, None] + sigmoid(t[:, 1])) / gh
    w = priors[:, 0, None, None] * np.exp(clamp(t[:, 2]))
    h = priors[:, 1, None, None] * np.exp(clamp(t[:, 3]))
    distance = distance_priors[:, None, None] * np.exp(clamp(t[:, 4]))
    sigma = None
    if log_variances:
        sigma = distance * np.exp(0.5 * clamp(pred[0, log_variances].astype(np.float64)))
    score = sigmoid(t[:, 5])
    cls = np.zeros_like(score, dtype=np.int64)
    if per > 6:
        logits = t[:, 6:]
        cls = logits.argmax(axis=1)
        score = score / np.exp(logits - logits.max(axis=1, keepdims=True)).sum(axis=1)
    found = []
    for p, i, j in zip(*np.nonzero(score >= score_threshold)):
        found.append({
            "cell": (int(i), int(j), int(p)),
            "box": (cx[p, i, j], cy[p, i, j], w[p, i, j], h[p, i, j]),
            "distance": float(distance[p, i, j]),
            "distance_sigma": None if sigma is None else float(sigma[p, i, j]),
            "class": int(cls[p, i, j]),
            "score": float(score[p, i, j]),
        })
    found.sort(key=lambda d: (-d["score"], d["cell"]))
    kept = []
    for d in found:
        if all(k["class"] != d["class"] or iou(k["box"], d["box"]) <= nms_iou for k in kept):
            kept.append(d)
    return kept


def to_camera(detection, head, width, height, camera):
    """A decoded detection in an image of width x height pixels taken with camera (fx, fy, cx,
    cy): its box [x0, y0, x1, y1] in pixels, metric distance and its sigma, and 3D position (x
    right, y down, z forward), as anchordist's Detector gives them."""
    fx, fy, cx0, cy0 = camera
    bx, by, bw, bh = detection["box"]
    reference = head.get("reference_focal")
    scale = reference / (fy / height) if reference and fy > 0 else 1.0
    distance = detection["distance"] / scale
    u, v = bx * width - 0.5, by * height - 0.5
    ray = np.array([(u - cx0) / fx, (v - cy0) / fy, 1.0])
    ray /= np.linalg.norm(ray)
    s = distance
    if head["distance_to"] == "bottom":
        # The bottom centre, half the class's height below the box centre, is at `distance`.
        height_3d = head["class_heights"][detection["class"]]
        b, c = height_3d * ray[1], height_3d * height_3d / 4 - distance * distance
        s = max((-b + math.sqrt(max(b * b - 4 * c, 0.0))) / 2, 0.0)
    return {
        "class": head["classes"][detection["class"]],
        "score": detection["score"],
        "bbox": [(bx - bw / 2) * width - 0.5, (by - bh / 2) * height - 0.5,
                 (bx + bw / 2) * width - 0.5, (by + bh / 2) * height - 0.5],
        "distance": distance,
        "distance_sigma": None if detection["distance_sigma"] is None
        else detection["distance_sigma"] / scale,
        "position": list(ray * s),
    }


def read_image(path):
    """[height, width, 3] uint8 RGB of a binary PPM, or of anything Pillow reads."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:2] == b"P6":
        fields, at = [], 2
        while len(fields) < 3:
            while data[at:at + 1].isspace():
                at += 1
            if data[at:at + 1] == b"#":
                at = data.index(b"\n", at)
                continue
            end = at
            while not data[end:end + 1].isspace():
                end += 1
            fields.append(int(data[at:end]))
            at = end
        width, height, maxval = fields
        assert maxval == 255, "8-bit PPM only"
        return np.frombuffer(data, np.uint8, width * height * 3, at + 1).reshape(height, width, 3)
    from PIL import Image  # optional
    return np.asarray(Image.open(path).convert("RGB"))


def main(argv):
    import argparse
    import onnxruntime as ort

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model")
    parser.add_argument("image")
    parser.add_argument("camera", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    parser.add_argument("--score", type=float, default=0.5)
    parser.add_argument("--nms", type=float, default=0.45)
    args = parser.parse_args(argv)
    session = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    head = json.loads(session.get_modelmeta().custom_metadata_map["anchordist.head"])
    _, _, height, width = session.get_inputs()[0].shape
    rgb = read_image(args.image)
    (pred,) = session.run(["pred"], {"input": resize(rgb, width, height)})
    for d in decode(pred, head, args.score, args.nms):
        d = to_camera(d, head, rgb.shape[1], rgb.shape[0], args.camera)
        x, y, z = d["position"]
        sigma = "" if d["distance_sigma"] is None else f" \u00b1 {d['distance_sigma']:.1f}"
        print(f"{d['class']} {d['score']:.2f} box [{d['bbox'][0]:.0f}, {d['bbox'][1]:.0f}, "
              f"{d['bbox'][2]:.0f}, {d['bbox'][3]:.0f}] distance {d['distance']:.1f}{sigma} m "
              f"at x {x:.2f} y {y:.2f} z {z:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
