"""KITTI-layout data as the engine's loader makes it (``src/data``): frames resized with the
same separable triangle filter (``src/data/resize.rs``), labels placed in the input with the
same pixel-centre mapping and f32 rounding (``src/data/loader.rs``), the head's ground truth
with the same distances, ignore regions and camera scale (``train::step::ground_truth``),
the photometric augmentation of docs/method.md §5 (``src/data/augment.rs``: saturation,
brightness, blur, inversion) and the engine's mirror and zoom (``src/data/zoom.rs``: labels,
camera and pixels moved alike; a zoom keeps the horizon); the same parameters, drawn from
numpy's generator, so the draws are not the engine's.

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
    return affine_projection(p, (sx, 0.5 * (sx - 1.0)), (sy, 0.5 * (sy - 1.0)))


def affine_projection(p, x, y):
    """The projection of the image whose pixel ``(u, v)`` moves to ``(x[0] u + x[1], y[0] v +
    y[1])`` (``camera::affine_projection``)."""
    q = list(p)
    for j in range(4):
        q[j] = x[0] * p[j] + x[1] * p[8 + j]
        q[4 + j] = y[0] * p[4 + j] + y[1] * p[8 + j]
    return q


def mirror_projection(p, width):
    """``camera::mirror_projection``: the projection of the image mirrored left to right, for
    points of the mirrored scene."""
    q = [0.0] * 12
    for j in range(4):
        sign = -1.0 if j == 0 else 1.0
        q[j] = sign * ((width - 1.0) * p[8 + j] - p[j])
        q[4 + j] = sign * p[4 + j]
        q[8 + j] = sign * p[8 + j]
    return q


ZOOM_MIN_VISIBLE = 0.5  # loader::MIN_VISIBLE
ZOOM_FILL = F32(0.5)  # zoom::FILL


class Zoom:
    """``zoom::Zoom``: the input seen through a lens of ``scale`` times the focal length, its
    window ``along`` (0..1) its range across and down."""

    def __init__(self, scale, along_x, along_y):
        self.scale, self.along_x, self.along_y = float(scale), float(along_x), float(along_y)

    def keeping_row(self, row, height):
        along_y = min(max((row + 0.5) / max(height, 1), 0.0), 1.0)
        return Zoom(self.scale, self.along_x, along_y)

    def maps(self, width, height):
        s = self.scale
        left = self.along_x * width * (1.0 - 1.0 / s)
        top = self.along_y * height * (1.0 - 1.0 / s)
        return (s, s * (0.5 - left) - 0.5), (s, s * (0.5 - top) - 0.5)

    def place(self, b, width, height):
        """``(clipped box, visible share)`` of box ``b`` of the input."""
        (ax, bx), (ay, by) = self.maps(width, height)
        moved = (F32(ax * float(b[0]) + bx), F32(ay * float(b[1]) + by),
                 F32(ax * float(b[2]) + bx), F32(ay * float(b[3]) + by))
        w, h = F32(max(width - 1, 0)), F32(max(height - 1, 0))
        clipped = (min(max(moved[0], F32(0)), w), min(max(moved[1], F32(0)), h),
                   min(max(moved[2], F32(0)), w), min(max(moved[3], F32(0)), h))

        def area(q):
            return float(F32(max(q[2] - q[0], F32(0)) * max(q[3] - q[1], F32(0))))

        full = area(moved)
        if full > 0.0:
            visible = min(area(clipped) / full, 1.0)
        else:
            visible = float(0.0 <= moved[0] <= w and 0.0 <= moved[1] <= h)
        return clipped, visible

    def warp(self, chw):
        """Bilinear, edges repeated, ``ZOOM_FILL`` where a pixel's centre leaves the input."""
        _, height, width = chw.shape
        (ax, bx), (ay, by) = self.maps(width, height)

        def taps(a, b, size):
            o = np.arange(size, dtype=np.float64)
            u = (o - b) / a
            inside = (u >= -0.5) & (u < size - 0.5)
            u = np.clip(u, 0.0, size - 1)
            i = np.floor(u).astype(np.int64)
            j = np.minimum(i + 1, size - 1)
            return inside, i, j, (u - i).astype(F32)

        cin, c0, c1, fx = taps(ax, bx, width)
        rin, r0, r1, fy = taps(ay, by, height)
        top, bottom = chw[:, r0, :], chw[:, r1, :]
        upper = top[:, :, c0] + fx * (top[:, :, c1] - top[:, :, c0])
        lower = bottom[:, :, c0] + fx * (bottom[:, :, c1] - bottom[:, :, c0])
        out = (upper + fy[None, :, None] * (lower - upper)).astype(F32)
        out[:, ~rin, :] = ZOOM_FILL
        out[:, :, ~cin] = ZOOM_FILL
        return out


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
    flip: float = 0.0
    zoom: tuple = (0.0, 1.0)  # probability, largest focal length factor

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
        flip, _ = decide(self.flip)
        zoom = None
        if self.zoom[0] > 0 and self.zoom[1] > 1:
            hit = rng.uniform() < self.zoom[0]
            scale = math.exp(math.log(self.zoom[1]) * (2.0 * rng.uniform() - 1.0))
            along = (rng.uniform(), rng.uniform())
            zoom = [scale, along[0], along[1]] if hit else None
        return {
            "blur_sigma": F32(ub * self.blur[1]) if blur and self.blur[1] > 0 else None,
            "saturation": factor(self.saturation[1], us) if sat else None,
            "brightness": factor(self.brightness[1], uv) if bri else None,
            "invert": bool(inv),
            "flip": bool(flip),
            "zoom": zoom,
        }


def apply_augmentation(chw: np.ndarray, changes: dict) -> np.ndarray:
    """Zoom, saturation, brightness, blur, inversion and mirror of a planar image, in the
    engine's order (``Augmentation::apply``); ``changes`` as :meth:`Augment.draw` gives them
    (the zoom's window already placed, :meth:`KittiDataset.sample` does it) or as the engine's
    ``debug dump`` records them."""
    x = chw.copy()
    if changes.get("zoom") is not None:
        x = Zoom(*changes["zoom"]).warp(x)
    if changes.get("saturation") is not None:
        x = scale_saturation(x, F32(changes["saturation"]))
    if changes.get("brightness") is not None:
        x = scale_value(x, F32(changes["brightness"]))
    if changes.get("blur_sigma") is not None:
        sigma = F32(changes["blur_sigma"])
        x = np.stack([gaussian_blur(plane, sigma) for plane in x])
    if changes.get("invert"):
        x = F32(1.0) - x
    if changes.get("flip"):
        x = x[:, :, ::-1]
    return np.ascontiguousarray(x, dtype=F32)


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
        sx, sy = w / w0, h / h0
        projection = scale_projection(p2, sx, sy)
        if changes is None:
            changes = augment.draw(rng) if augment is not None else {}
        zoom = changes.get("zoom")
        if zoom is not None:
            # A zoom keeps the horizon (``Zoom::keeping_row`` in the loader).
            zoom = Zoom(*zoom).keeping_row(projection[6], h)
            changes = dict(changes, zoom=[zoom.scale, zoom.along_x, zoom.along_y])
        flip = bool(changes.get("flip"))
        pixels = apply_augmentation(pixels, changes)

        def place(b):
            """``(box in the input, visible share)``: resized, zoomed and clipped, mirrored."""
            placed = (
                F32(scale_coordinate(float(b[0]), sx)),
                F32(scale_coordinate(float(b[1]), sy)),
                F32(scale_coordinate(float(b[2]), sx)),
                F32(scale_coordinate(float(b[3]), sy)),
            )
            visible = 1.0
            if zoom is not None:
                placed, visible = zoom.place(placed, w, h)
            if flip:
                last = float(w) - 1.0
                placed = (F32(last - float(placed[2])), placed[1], F32(last - float(placed[0])), placed[3])
            return placed, visible

        def normalise(b):
            half = F32(0.5)
            return (
                F32((b[0] + half) / F32(w)),
                F32((b[1] + half) / F32(h)),
                F32((b[2] + half) / F32(w)),
                F32((b[3] + half) / F32(h)),
            )

        objects, ignore, cut = [], [], []
        for o in labels:
            if o.kind not in CLASSES:
                continue
            if o.kind in self.classes:
                loc = [float(v) for v in o.location]
                if self.head.distance_to == "centre":
                    loc[1] -= float(o.dimensions[0]) / 2.0
                distance = F32(math.sqrt(loc[0] * loc[0] + loc[1] * loc[1] + loc[2] * loc[2]))
                bbox, visible = place(o.bbox)
                if visible < ZOOM_MIN_VISIBLE:
                    # Cut by the zoom: too little left to find, too much for background.
                    if visible > 0.0:
                        cut.append(normalise(bbox))
                    continue
                location = (F32(-o.location[0]), *o.location[1:]) if flip else o.location
                objects.append(
                    Target(o.kind, bbox, normalise(bbox), distance, o.location[2], location, o.dimensions)
                )
            elif o.kind == "DontCare" or (
                self.neighbours_as_ignore and NEIGHBOURS.get(o.kind) in self.classes
            ):
                bbox, visible = place(o.bbox)
                if visible > 0.0:
                    ignore.append(normalise(bbox))
        if zoom is not None:
            projection = affine_projection(projection, *zoom.maps(w, h))
        if flip:
            projection = mirror_projection(projection, float(w))
        sample = Sample(frame, pixels, objects, ignore + cut, projection, (w0, h0))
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
