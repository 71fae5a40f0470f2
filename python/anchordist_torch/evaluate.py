"""The twin's own evaluation and detection, as the engine's (``src/eval``, ``src/detector.rs``):
the association protocol's depth metrics (docs/method.md §7: every ground-truth object with the
predictor of its cell whose 3D centre is nearest the object's), and detections in pixels of
the image with their distances in metres and 3D centres.

``python -m anchordist_torch.evaluate --weights model.safetensors --data D [--split S]``
prints the association metrics as JSON.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from . import data, weights
from .head import decode, decode_image

# Each class's mean height (``ObjectClass::mean_dimensions``, stored in f32 there).
MEAN_HEIGHT = {k: float(np.float32(v)) for k, v in {
    "Car": 1.526, "Van": 2.207, "Truck": 3.252, "Pedestrian": 1.761, "Person_sitting": 1.275,
    "Cyclist": 1.737, "Tram": 3.529, "Misc": 1.907}.items()}


def ray_through_pixel(fx, fy, cx, cy, u, v):
    d = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
    return d / math.sqrt(float(d @ d))


def centre_from_ray(camera, u, v, distance, distance_to, height):
    """The 3D centre on the ray through pixel (u, v) (``head::position::centre_from_ray``)."""
    r = ray_through_pixel(*camera, u, v)
    if distance_to == "centre":
        s = distance
    else:
        b, c = height * r[1], height * height / 4.0 - distance * distance
        s = max((-b + math.sqrt(max(b * b - 4.0 * c, 0.0))) / 2.0, 0.0)
    return r * s


def depth_metrics(pairs):
    """delta1-3, AbsRel, SqRel, RMSE, RMSE_log over (true, estimated) depths
    (``eval::metrics::depth_metrics``)."""
    pairs = [(d, e) for d, e in pairs if d > 0 and e > 0 and math.isfinite(d) and math.isfinite(e)]
    n = len(pairs)
    out = {"count": n}
    if n == 0:
        return out
    ratio = [max(e / d, d / e) for d, e in pairs]
    for i in (1, 2, 3):
        out[f"delta{i}"] = sum(r < 1.25**i for r in ratio) / n
    out["abs_rel"] = sum(abs(e - d) / d for d, e in pairs) / n
    out["sq_rel"] = sum((e - d) ** 2 / d for d, e in pairs) / n
    out["rmse"] = math.sqrt(sum((e - d) ** 2 for d, e in pairs) / n)
    out["rmse_log"] = math.sqrt(sum((math.log(e) - math.log(d)) ** 2 for d, e in pairs) / n)
    return out


def _camera(projection):
    return projection[0], projection[5], projection[2], projection[6]


@torch.no_grad()
def association(net, dataset: data.KittiDataset, batch: int = 8) -> dict:
    """The association protocol's depth metrics of ``net`` on every frame of ``dataset``."""
    head = net.config.head
    w, h = net.config.width, net.config.height
    net.eval()
    pairs = []
    for start in range(0, len(dataset), batch):
        samples = [dataset.sample(i) for i in range(start, min(start + batch, len(dataset)))]
        images, _ = data.collate(samples)
        y = net(images)
        dec = decode(y, head)
        gh, gw = y.shape[2], y.shape[3]
        for b, s in enumerate(samples):
            camera = _camera(s.projection)
            scale = head.distance_scale(s.projection[5] / h)
            for t in s.objects:
                left, top, right, bottom = (float(v) for v in t.bbox_normalised)
                x, yc = (left + right) / 2.0, (top + bottom) / 2.0
                j = min(max(math.floor(x * gw), 0), gw - 1)
                i = min(max(math.floor(yc * gh), 0), gh - 1)
                truth = np.array([float(t.location[0]),
                                  float(t.location[1]) - float(t.dimensions[0]) / 2.0,
                                  float(t.location[2])])
                best = None
                for p in range(head.predictors):
                    klass = head.classes[int(dec.class_index[b, p, i, j])] if head.score_channels else head.classes[0]
                    centre = centre_from_ray(
                        camera,
                        dec.x[b, p, i, j].item() * w - 0.5,
                        dec.y[b, p, i, j].item() * h - 0.5,
                        dec.distance[b, p, i, j].item() / scale,
                        head.distance_to,
                        MEAN_HEIGHT.get(klass, MEAN_HEIGHT["Car"]),
                    )
                    d2 = float(((centre - truth) ** 2).sum())
                    if best is None or d2 < best[0]:
                        best = (d2, centre)
                pairs.append((truth[2], best[1][2]))
    return depth_metrics(pairs)


@torch.no_grad()
def detect(net, image: np.ndarray, camera, score_threshold=0.5, nms_iou=0.45) -> list:
    """Detections of one ``[h, w, 3]`` uint8 RGB image with intrinsics ``(fx, fy, cx, cy)``,
    as ``Detector::detect``: boxes in pixels of the image, distances in metres."""
    head = net.config.head
    net.eval()
    x = torch.from_numpy(data.resize(image, net.config.width, net.config.height))[None]
    found = decode_image(net(x), head, 0, score_threshold, nms_iou)
    hgt, wid = float(image.shape[0]), float(image.shape[1])
    scale = head.distance_scale(camera[1] / hgt)
    out = []
    for d in found:
        bx, by, bw, bh = d.box
        klass = head.classes[d.class_index] if head.score_channels else head.classes[0]
        distance = d.distance / scale
        out.append({
            "class": klass,
            "score": d.score,
            "bbox": [(bx - bw / 2) * wid - 0.5, (by - bh / 2) * hgt - 0.5,
                     (bx + bw / 2) * wid - 0.5, (by + bh / 2) * hgt - 0.5],
            "distance": distance,
            "position": centre_from_ray(camera, bx * wid - 0.5, by * hgt - 0.5, distance,
                                        head.distance_to, MEAN_HEIGHT.get(klass, MEAN_HEIGHT["Car"])).tolist(),
        })
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m anchordist_torch.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True, help="safetensors model (its metadata's cfg)")
    p.add_argument("--data", required=True)
    p.add_argument("--split", help="split file (default: ImageSets/val.txt if present, else all)")
    args = p.parse_args(argv)
    import os

    split = args.split
    if split is None and os.path.exists(os.path.join(args.data, "ImageSets", "val.txt")):
        split = os.path.join(args.data, "ImageSets", "val.txt")
    try:
        net = weights.load(args.weights)
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"error: {args.weights}: {e}")
    c = net.config
    dataset = data.KittiDataset(args.data, c.head, c.width, c.height, split)
    print(json.dumps({"association": association(net, dataset)}))


if __name__ == "__main__":
    main()
