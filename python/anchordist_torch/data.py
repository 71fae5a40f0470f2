"""KITTI-layout data as the engine's loader makes it (``src/data``): frames resized with the
same separable triangle filter (``src/data/resize.rs``), labels placed in the input with the
same pixel-centre mapping and f32 rounding (``src/data/loader.rs``), the head's ground truth
with the same distances, ignore regions and camera scale (``train::step::ground_truth``),
and the photometric augmentation of docs/method.md §5 (``src/data/augment.rs``: saturation,
brightness, blur, inversion; the same parameters, drawn from numpy's generator, so the draws
are not the engine's).

Layout: ``ROOT/training/{image_2,label_2,calib}`` or those folders directly under ROOT;
frames are those of a split file, else every ``label_2/*.txt``, sorted.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from .cfg import HeadConfig
from .loss import GroundTruth, ImageTruth

F32 = np.float32
CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")
NEIGHBOURS = {"Van": "Car", "Person_sitting": "Pedestrian"}
IMAGE_EXTENSIONS = ("png", "jpg", "jpeg")


class DataError(ValueError):
    """A frame whose files cannot be read, naming the file."""


@dataclass
class LabelObject:
    kind: str
    truncated: np.float32
    occluded: int
    bbox: tuple  # left, top, right, bottom: f32 pixels
    dimensions: tuple  # h, w, l: f32 metres
    location: tuple  # x, y, z: f32 metres, bottom centre
    rotation_y: np.float32


def read_labels(path: str) -> list:
    objects = []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) not in (15, 16):
                raise DataError(f"{path}: line {number}: expected 15 fields, found {len(fields)}")
            v = [F32(x) for x in fields[1:15]]
            objects.append(
                LabelObject(
                    kind=fields[0],
                    truncated=v[0],
                    occluded=int(float(fields[2])),
                    bbox=tuple(v[3:7]),
                    dimensions=tuple(v[7:10]),
                    location=tuple(v[10:13]),
                    rotation_y=v[13],
                )
            )
    return objects


def read_p2(path: str) -> list:
    with open(path, encoding="utf-8") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key.strip() in ("P2", "P_rect_02"):
                values = [float(t) for t in rest.split()]
                if len(values) != 12:
                    raise DataError(f"{path}: P2 has {len(values)} values, expected 12")
                return values
    raise DataError(f"{path}: no P2")


def read_image(path: str) -> np.ndarray:
    """``[h, w, 3]`` uint8 RGB."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def triangle_taps(src_len: int, dst_len: int):
    """``(first, weights)`` per output sample (``triangle_taps``: f64 positions, f32 weights
    normalised in f32 in order)."""
    scale = dst_len / src_len
    radius = max(1.0 / scale, 1.0)
    taps = []
    for i in range(dst_len):
        centre = (i + 0.5) / scale - 0.5
        lo = int(max(math.floor(centre - radius) + 1.0, 0.0))
        hi = int(min(math.ceil(centre + radius) - 1.0, src_len - 1.0))
        weights = [F32(max(1.0 - abs(j - centre) / radius, 0.0)) for j in range(lo, max(hi, lo) + 1)]
        total = F32(0.0)
        for w in weights:
            total = F32(total + w)
        if total > 0:
            weights = [F32(w / total) for w in weights]
        else:
            weights = [F32(1.0)]
        taps.append((lo, weights))
    return taps


def _tap_matrix(taps):
    """Tap positions and weights as ``[dst, most taps]`` arrays, zero-padded."""
    most = max(len(w) for _, w in taps)
    index = np.zeros((len(taps), most), dtype=np.int64)
    weight = np.zeros((len(taps), most), dtype=F32)
    for i, (first, w) in enumerate(taps):
        index[i, : len(w)] = np.arange(first, first + len(w))
        weight[i, : len(w)] = w
    return index, weight


def resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Planar RGB ``[3, height, width]`` f32 in [0, 1] (``Resizer::resize``: rows resized to
    the output width, then columns, each sum in tap order in f32)."""
    h0, w0, _ = image.shape
    cols, col_w = _tap_matrix(triangle_taps(w0, width))
    rows, row_w = _tap_matrix(triangle_taps(h0, height))
    src = image.astype(F32)
    wide = np.zeros((h0, width, 3), dtype=F32)
    for k in range(cols.shape[1]):
        wide += col_w[None, :, k, None] * src[:, cols[:, k], :]
    out = np.zeros((height, width, 3), dtype=F32)
    for k in range(rows.shape[1]):
        out += row_w[:, k, None, None] * wide[rows[:, k], :, :]
    out = np.clip(out / F32(255.0), 0.0, 1.0).astype(F32)
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def scale_coordinate(u: float, s: float) -> float:
    return (u + 0.5) * s - 0.5


def scale_projection(p, sx, sy):
    q = list(p)
    for j in range(4):
        q[j] = sx * p[j] + 0.5 * (sx - 1.0) * p[8 + j]
        q[4 + j] = sy * p[4 + j] + 0.5 * (sy - 1.0) * p[8 + j]
    return q


@dataclass
class Target:
    """One object as the network sees it (``loader::Target``)."""

    kind: str
    bbox: tuple  # input pixels, f32
    bbox_normalised: tuple  # fractions of the input, f32
    distance: np.float32  # metres, to the head's point
    depth: np.float32
    location: tuple
    dimensions: tuple


@dataclass
class Sample:
    frame: str
    image: np.ndarray  # [3, h, w]
    objects: list
    ignore_normalised: list  # f32 edge boxes
    projection: list  # P2 of the input
    original_size: tuple
    truth: ImageTruth = field(default=None)


@dataclass
class Augment:
    """Probabilities and strengths of ``AugmentConfig::default()``."""

    blur: tuple = (0.1, 1.5)
    saturation: tuple = (0.5, 1.5)
    brightness: tuple = (0.5, 1.5)
    invert: float = 0.05

    def draw(self, rng: np.random.Generator) -> dict:
        """The changes for one image, as ``AugmentConfig::draw`` decides them (two draws per
        change whatever the outcome), from numpy's generator."""
        def decide(p):
            return rng.uniform() < p, rng.uniform()

        def factor(s, u):
            return F32(math.exp(math.log(max(s, 1.0)) * (2.0 * u - 1.0)))

        blur, ub = decide(self.blur[0])
        sat, us = decide(self.saturation[0])
        bri, uv = decide(self.brightness[0])
        inv, _ = decide(self.invert)
        return {
            "blur_sigma": F32(ub * self.blur[1]) if blur and self.blur[1] > 0 else None,
            "saturation": factor(self.saturation[1], us) if sat else None,
            "brightness": factor(self.brightness[1], uv) if bri else None,
            "invert": bool(inv),
        }

    def apply(self, chw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return apply_augmentation(chw, self.draw(rng))


def apply_augmentation(chw: np.ndarray, changes: dict) -> np.ndarray:
    """Saturation, brightness, blur, inversion of a planar image, in the engine's order
    (``Augmentation::apply``); ``changes`` as :meth:`Augment.draw` gives them or as the
    engine's ``debug dump`` records them."""
    x = chw.copy()
    if changes.get("saturation") is not None:
        x = scale_saturation(x, F32(changes["saturation"]))
    if changes.get("brightness") is not None:
        x = scale_value(x, F32(changes["brightness"]))
    if changes.get("blur_sigma") is not None:
        sigma = F32(changes["blur_sigma"])
        x = np.stack([gaussian_blur(plane, sigma) for plane in x])
    if changes.get("invert"):
        x = F32(1.0) - x
    return x.astype(F32)


def scale_saturation(x, k):
    v, lo = x.max(axis=0), x.min(axis=0)
    grey = v <= lo
    kk = np.minimum(k, np.where(grey, 1.0, v / np.where(grey, 1.0, v - lo))).astype(F32)
    out = np.clip(v - kk * (v - x), 0.0, 1.0)
    return np.where(grey, x, out).astype(F32)


def scale_value(x, k):
    v = x.max(axis=0)
    kk = np.where(v > 0, np.minimum(k, 1.0 / np.where(v > 0, v, 1.0)), k).astype(F32)
    return np.clip(x * kk, 0.0, 1.0).astype(F32)


def gaussian_blur(plane, sigma):
    if sigma <= 0:
        return plane
    radius = int(min(math.ceil(3.0 * sigma), 64))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-(offsets * offsets).astype(F32) / F32(2.0 * sigma * sigma)).astype(F32)
    kernel /= kernel.sum()
    h, w = plane.shape
    cols = np.clip(np.arange(w)[:, None] + offsets[None, :], 0, w - 1)
    tmp = (plane[:, cols] * kernel).sum(axis=-1)
    rows = np.clip(np.arange(h)[:, None] + offsets[None, :], 0, h - 1)
    return (tmp[rows, :] * kernel[None, :, None]).sum(axis=1).astype(F32)


class KittiDataset:
    """Frames of a KITTI-layout dataset at one input size, with the head's targets."""

    def __init__(self, root: str, head: HeadConfig, width: int, height: int, split: str | None = None,
                 neighbours_as_ignore: bool = True):
        base = os.path.join(root, "training")
        base = base if os.path.isdir(base) else root
        self.image_dir = os.path.join(base, "image_2")
        self.label_dir = os.path.join(base, "label_2")
        self.calib_dir = os.path.join(base, "calib")
        if split is not None:
            path = split if os.path.exists(split) or os.path.isabs(split) else os.path.join(root, split)
            with open(path, encoding="utf-8") as f:
                self.frames = [line.strip() for line in f if line.strip()]
        else:
            self.frames = sorted(
                name[:-4] for name in os.listdir(self.label_dir) if name.endswith(".txt")
            )
        self.head = head
        self.width, self.height = width, height
        self.classes = [c for c in head.classes if c in CLASSES]
        self.neighbours_as_ignore = neighbours_as_ignore

    def __len__(self):
        return len(self.frames)

    def image_path(self, frame: str) -> str:
        for ext in IMAGE_EXTENSIONS:
            path = os.path.join(self.image_dir, f"{frame}.{ext}")
            if os.path.isfile(path):
                return path
        return os.path.join(self.image_dir, f"{frame}.png")

    def sample(self, index: int, augment: Augment | None = None, rng=None,
               changes: dict | None = None) -> Sample:
        """Frame ``index`` resized, augmented by ``augment`` drawing from ``rng`` or by the
        given ``changes``, with its targets."""
        frame = self.frames[index]
        labels = read_labels(os.path.join(self.label_dir, f"{frame}.txt"))
        p2 = read_p2(os.path.join(self.calib_dir, f"{frame}.txt"))
        image = read_image(self.image_path(frame))
        h0, w0, _ = image.shape
        w, h = self.width, self.height
        pixels = resize(image, w, h)
        if changes is not None:
            pixels = apply_augmentation(pixels, changes)
        elif augment is not None:
            pixels = augment.apply(pixels, rng)
        sx, sy = w / w0, h / h0

        def place(b):
            return (
                F32(scale_coordinate(float(b[0]), sx)),
                F32(scale_coordinate(float(b[1]), sy)),
                F32(scale_coordinate(float(b[2]), sx)),
                F32(scale_coordinate(float(b[3]), sy)),
            )

        def normalise(b):
            half = F32(0.5)
            return (
                F32((b[0] + half) / F32(w)),
                F32((b[1] + half) / F32(h)),
                F32((b[2] + half) / F32(w)),
                F32((b[3] + half) / F32(h)),
            )

        objects, ignore = [], []
        for o in labels:
            if o.kind not in CLASSES:
                continue
            if o.kind in self.classes:
                loc = [float(v) for v in o.location]
                if self.head.distance_to == "centre":
                    loc[1] -= float(o.dimensions[0]) / 2.0
                distance = F32(math.sqrt(loc[0] * loc[0] + loc[1] * loc[1] + loc[2] * loc[2]))
                bbox = place(o.bbox)
                objects.append(
                    Target(o.kind, bbox, normalise(bbox), distance, o.location[2], o.location, o.dimensions)
                )
            elif o.kind == "DontCare" or (
                self.neighbours_as_ignore and NEIGHBOURS.get(o.kind) in self.classes
            ):
                ignore.append(normalise(place(o.bbox)))
        projection = scale_projection(p2, sx, sy)
        sample = Sample(frame, pixels, objects, ignore, projection, (w0, h0))
        sample.truth = self.ground_truth(sample)
        return sample

    def ground_truth(self, sample: Sample) -> ImageTruth:
        """The head's ground truth of a sample (``train::step::ground_truth``)."""
        scale = self.head.distance_scale(sample.projection[5] / self.height)

        def centre_box(b):
            return (
                (float(b[0]) + float(b[2])) / 2.0,
                (float(b[1]) + float(b[3])) / 2.0,
                float(F32(b[2] - b[0])),
                float(F32(b[3] - b[1])),
            )

        objects = [
            GroundTruth(centre_box(t.bbox_normalised), float(t.distance) * scale, self.classes.index(t.kind))
            for t in sample.objects
            if t.distance > 0
        ]
        return ImageTruth(objects, [centre_box(b) for b in sample.ignore_normalised])


def collate(samples: list):
    """``(images [n, 3, h, w], truths)``."""
    images = torch.from_numpy(np.stack([s.image for s in samples]))
    return images, [s.truth for s in samples]
