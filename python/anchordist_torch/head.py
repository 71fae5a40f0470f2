"""The anchor-distance head's output and its decoding (docs/method.md §3, ``src/head/decode.rs``),
with greedy per-class non-maximum suppression: the reference decoder of the raw output
``[n, k (6 + C), gh, gw]``, whose channels ``p (6 + C) + 0..6`` hold ``tx, ty, tw, th, td,
to`` of predictor p and the next C its class scores.

With ``distance_uncertainty``, k log-variances ``ts`` follow the predictors' blocks, and a
distance's standard deviation is ``d exp(ts / 2)`` (``ts`` clamped to [-20, 20]).

Decoding: ``bx = (j + sigmoid(tx)) / gw``, ``by = (i + sigmoid(ty)) / gh``, ``bw = w_p
exp(tw)``, ``bh = h_p exp(th)`` (exponents clamped to [-20, 20]), ``d = prior_p exp(td)``,
objectness ``sigmoid(to)``, score ``objectness * max softmax(classes)``. Distances are those
the network learned: with a ``reference_focal``, divide by ``head.distance_scale(fy /
height)`` for metres (see ``detect``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .cfg import HeadConfig

EXP_CLAMP = 20.0


LOG_VARIANCE_LIMIT = 20.0


def split_output(y: torch.Tensor, head: HeadConfig) -> torch.Tensor:
    """The predictors' blocks of ``[n, k (6 + C) (+ k), gh, gw]`` as ``[n, k, 6 + C, gh,
    gw]`` (without the log-variances that may follow them)."""
    n, c, gh, gw = y.shape
    if c != head.output_channels:
        raise ValueError(f"head output has {c} channels, the head needs {head.output_channels}")
    k, per = head.predictors, head.values_per_predictor
    return y[:, : k * per].reshape(n, k, per, gh, gw)


def log_variances(y: torch.Tensor, head: HeadConfig):
    """The distance log-variances ``[n, k, gh, gw]``, or None for a head without them."""
    if not head.distance_uncertainty:
        return None
    k, per = head.predictors, head.values_per_predictor
    return y[:, k * per : k * per + k]


@dataclass
class Decoded:
    """Every predictor decoded, each field ``[n, k, gh, gw]`` (f64)."""

    x: torch.Tensor
    y: torch.Tensor
    w: torch.Tensor
    h: torch.Tensor
    distance: torch.Tensor
    objectness: torch.Tensor
    class_index: torch.Tensor
    score: torch.Tensor
    distance_sigma: torch.Tensor | None = None  # metres: distance exp(ts / 2)


def decode(y: torch.Tensor, head: HeadConfig) -> Decoded:
    """Decodes every predictor, in f64 (differentiable)."""
    t = split_output(y.double(), head)
    n, k, _, gh, gw = t.shape
    dev = t.device
    j = torch.arange(gw, dtype=torch.float64, device=dev).view(1, 1, 1, gw)
    i = torch.arange(gh, dtype=torch.float64, device=dev).view(1, 1, gh, 1)
    priors = torch.tensor(head.prior_boxes, dtype=torch.float64, device=dev)
    dist_prior = torch.tensor(
        [head.distance_prior_of(p) for p in range(k)], dtype=torch.float64, device=dev
    ).view(1, k, 1, 1)
    x = (j + torch.sigmoid(t[:, :, 0])) / gw
    yy = (i + torch.sigmoid(t[:, :, 1])) / gh
    w = priors[:, 0].view(1, k, 1, 1) * torch.exp(t[:, :, 2].clamp(-EXP_CLAMP, EXP_CLAMP))
    h = priors[:, 1].view(1, k, 1, 1) * torch.exp(t[:, :, 3].clamp(-EXP_CLAMP, EXP_CLAMP))
    distance = dist_prior * torch.exp(t[:, :, 4].clamp(-EXP_CLAMP, EXP_CLAMP))
    objectness = torch.sigmoid(t[:, :, 5])
    if head.score_channels:
        probs = torch.softmax(t[:, :, 6:], dim=2)
        p_class, class_index = probs.max(dim=2)
    else:
        p_class = torch.ones_like(objectness)
        class_index = torch.zeros_like(objectness, dtype=torch.long)
    ts = log_variances(y.double(), head)
    sigma = None
    if ts is not None:
        sigma = distance * torch.exp(0.5 * ts.clamp(-LOG_VARIANCE_LIMIT, LOG_VARIANCE_LIMIT))
    return Decoded(x, yy, w, h, distance, objectness, class_index, objectness * p_class, sigma)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of centre-size boxes ``[..., 4]`` and ``[..., 4]``, broadcast (``CentreBox::iou``);
    0 where the union is empty."""
    al, at = a[..., 0] - a[..., 2] / 2, a[..., 1] - a[..., 3] / 2
    ar, ab = a[..., 0] + a[..., 2] / 2, a[..., 1] + a[..., 3] / 2
    bl, bt = b[..., 0] - b[..., 2] / 2, b[..., 1] - b[..., 3] / 2
    br, bb = b[..., 0] + b[..., 2] / 2, b[..., 1] + b[..., 3] / 2
    iw = (torch.minimum(ar, br) - torch.maximum(al, bl)).clamp_min(0)
    ih = (torch.minimum(ab, bb) - torch.maximum(at, bt)).clamp_min(0)
    inter = iw * ih
    union = a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter
    return torch.where(union > 0, inter / torch.where(union > 0, union, 1.0), 0.0)


@dataclass
class Detection:
    cell: tuple  # (row, column, predictor)
    box: tuple  # (x, y, w, h) relative to the image
    distance: float
    objectness: float
    class_index: int
    score: float
    distance_sigma: float | None = None


def non_maximum_suppression(found: list, iou: float) -> list:
    """Best first; a detection is dropped when a kept one of its class overlaps it by more
    than ``iou``. Equal scores are ordered by cell (``non_maximum_suppression``)."""
    found = sorted(found, key=lambda d: (-d.score, d.cell))
    kept = []
    for d in found:
        box = torch.tensor(d.box, dtype=torch.float64)
        if all(
            k.class_index != d.class_index
            or box_iou(torch.tensor(k.box, dtype=torch.float64), box).item() <= iou
            for k in kept
        ):
            kept.append(d)
    return kept


@torch.no_grad()
def decode_image(y: torch.Tensor, head: HeadConfig, b: int, threshold: float, nms_iou: float):
    """The detections of image b: every predictor with a score of at least ``threshold``,
    then NMS at ``nms_iou`` (``decode_image``)."""
    d = decode(y[b : b + 1], head)
    keep = (d.score[0] >= threshold).nonzero().tolist()
    found = []
    for p, i, j in keep:
        found.append(
            Detection(
                cell=(i, j, p),
                box=(
                    d.x[0, p, i, j].item(),
                    d.y[0, p, i, j].item(),
                    d.w[0, p, i, j].item(),
                    d.h[0, p, i, j].item(),
                ),
                distance=d.distance[0, p, i, j].item(),
                objectness=d.objectness[0, p, i, j].item(),
                class_index=int(d.class_index[0, p, i, j].item()),
                score=d.score[0, p, i, j].item(),
                distance_sigma=None if d.distance_sigma is None else d.distance_sigma[0, p, i, j].item(),
            )
        )
    return non_maximum_suppression(found, nms_iou)
