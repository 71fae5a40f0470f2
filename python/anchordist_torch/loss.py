"""The training loss of docs/method.md §5, term by term as ``src/head/loss.rs`` computes it, in
f64, with the gradient left to autograd.

Per image: each ground-truth object goes to the cell holding its box centre and to one
predictor there (nearest anchor distance in the distance format, or best prior-box IoU for
the 2D-anchor baselines); when two objects claim one predictor the nearer wins and the other
is left out for the step. Assigned predictors get the CIoU box loss, the distance loss,
objectness BCE towards 1, class cross-entropy and, with log-variances, the Gaussian
negative log-likelihood of the distance error with the error held fixed; the others objectness BCE towards 0, unless
their decoded box overlaps a ground-truth box or an ignore region by more than the ignore
IoU, in which case they get no loss. Every term is weighted, summed over predictors and
divided by the number of images. Each term is one function below, so that a new one is one
more function and one more line in :func:`head_loss`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from .cfg import HeadConfig
from .head import LOG_VARIANCE_LIMIT, box_iou, decode, log_variances, split_output


@dataclass
class LossWeights:
    """The weights of ``LossWeights::default()``."""

    bbox: float = 5.0
    distance: float = 5.0
    objectness: float = 5.0
    no_objectness: float = 1.0
    classes: float = 1.0
    uncertainty: float = 1.0
    ignore_iou: float = 0.6


@dataclass
class GroundTruth:
    bbox: tuple  # (x, y, w, h) relative to the image
    distance: float  # what the head learns: metres times the head's distance scale
    class_index: int = 0


@dataclass
class ImageTruth:
    objects: list = field(default_factory=list)
    ignore: list = field(default_factory=list)  # (x, y, w, h) boxes


def apply_format(fmt: str, d):
    """``f(d)`` of the distance format."""
    if fmt == "normal":
        return d
    if fmt == "log":
        return math.log(d) if isinstance(d, float) else torch.log(d)
    return d * d


def size_iou(a, b) -> float:
    inter = min(a[0], b[0]) * min(a[1], b[1])
    union = a[0] * a[1] + b[0] * b[1] - inter
    return inter / union if union > 0 else 0.0


def assign(head: HeadConfig, gh: int, gw: int, obj: GroundTruth):
    """The predictor ``(row, column, index)`` an object goes to (``assign``)."""
    x, y, w, h = obj.bbox
    j = min(max(math.floor(x * gw), 0), gw - 1)
    i = min(max(math.floor(y * gh), 0), gh - 1)
    k = head.predictors
    if head.assignment == "anchor_distance":
        target = apply_format(head.format, obj.distance)
        gaps = [abs(apply_format(head.format, a) - target) for a in head.anchor_distances]
        p = min(range(k), key=lambda q: gaps[q])  # the first of equals, as min_by
    else:
        ious = [size_iou((w, h), head.prior_boxes[q]) for q in range(k)]
        best = max(ious)
        p = max(q for q in range(k) if ious[q] == best)  # the last of equals, as max_by
    return i, j, p


def assignments(head: HeadConfig, truth: list, gh: int, gw: int):
    """``(owners, conflicts)``: ``owners`` lists ``(b, p, i, j, object)`` of every assigned
    predictor, nearer objects first; ``conflicts`` counts the objects left out."""
    owners, conflicts = [], 0
    for b, image in enumerate(truth):
        taken = set()
        order = sorted(range(len(image.objects)), key=lambda o: image.objects[o].distance)
        for o in order:
            i, j, p = assign(head, gh, gw, image.objects[o])
            if (i, j, p) in taken:
                conflicts += 1
                continue
            taken.add((i, j, p))
            owners.append((b, p, i, j, image.objects[o]))
    return owners, conflicts


def softplus(x):
    """``ln(1 + e^x)``, stable for any x."""
    return torch.relu(x) + torch.log1p(torch.exp(-x.abs()))


def ciou_loss(pred: torch.Tensor, target: torch.Tensor):
    """CIoU loss ``1 - IoU + rho^2 / c^2 + alpha v`` of centre-size boxes ``[m, 4]``, and the
    IoU (``ciou_loss`` in ``src/head/ciou.rs``; alpha's dependence on the box is part of the
    gradient there, as autograd gives it here)."""
    px, py, pw, ph = pred.unbind(-1)
    tx, ty, tw, th = target.unbind(-1)
    l1, t1, r1, b1 = px - pw / 2, py - ph / 2, px + pw / 2, py + ph / 2
    l2, t2, r2, b2 = tx - tw / 2, ty - th / 2, tx + tw / 2, ty + th / 2
    iw = (torch.minimum(r1, r2) - torch.maximum(l1, l2)).clamp_min(0)
    ih = (torch.minimum(b1, b2) - torch.maximum(t1, t2)).clamp_min(0)
    inter = iw * ih
    union = pw * ph + tw * th - inter
    iou = inter / union
    cw = torch.maximum(r1, r2) - torch.minimum(l1, l2)
    ch = torch.maximum(b1, b2) - torch.minimum(t1, t2)
    c2 = cw * cw + ch * ch + 1e-12
    rho2 = (px - tx) ** 2 + (py - ty) ** 2
    v = 4.0 / (math.pi * math.pi) * (torch.atan(tw / th) - torch.atan(pw / ph)) ** 2
    s = 1.0 - iou + v
    alpha_v = torch.where(v > 0, v * v / torch.where(v > 0, s, 1.0), 0.0)
    return 1.0 - iou + rho2 / c2 + alpha_v, iou


def distance_error(fmt: str, predicted, truth):
    """The normalised distance error of the format: normal ``(d' - d) / d``, log ``ln d' -
    ln d``, squared ``(d'^2 - d^2) / (2 d^2)`` (``distance_error``)."""
    if fmt == "normal":
        return (predicted - truth) / truth
    if fmt == "log":
        return torch.log(predicted) - torch.log(truth)
    return (predicted * predicted - truth * truth) / (2.0 * truth * truth)


def box_term(boxes, targets, weights: LossWeights, scale: float):
    loss, iou = ciou_loss(boxes, targets)
    return weights.bbox * loss.sum() * scale, iou


def distance_term(predicted, truth, fmt: str, weights: LossWeights, scale: float):
    e = distance_error(fmt, predicted, truth)
    return weights.distance * (e * e).sum() * scale


def uncertainty_term(e, ts, weights: LossWeights, scale: float):
    """The Gaussian negative log-likelihood ``(e^2 e^-ts + ts) / 2`` of the normalised
    distance error ``e`` under the log-variance ``ts`` (clamped to [-20, 20]), with ``e``
    held fixed: it trains the log-variances alone (``gaussian_nll``)."""
    s = ts.clamp(-LOG_VARIANCE_LIMIT, LOG_VARIANCE_LIMIT)
    e = e.detach()
    return weights.uncertainty * (0.5 * (e * e * torch.exp(-s) + s)).sum() * scale


def objectness_term(to, weights: LossWeights, scale: float):
    return weights.objectness * softplus(-to).sum() * scale


def no_objectness_term(to, weights: LossWeights, scale: float):
    return weights.no_objectness * softplus(to).sum() * scale


def class_term(logits, classes, weights: LossWeights, scale: float):
    if logits.shape[-1] == 0:
        return logits.new_zeros(())
    picked = logits.gather(1, classes.view(-1, 1)).squeeze(1)
    return weights.classes * (torch.logsumexp(logits, dim=1) - picked).sum() * scale


@dataclass
class LossTerms:
    """The loss of a batch, term by term (tensors, weighted and divided by the images)."""

    bbox: torch.Tensor
    distance: torch.Tensor
    objectness: torch.Tensor
    no_objectness: torch.Tensor
    classes: torch.Tensor
    uncertainty: torch.Tensor
    assigned: int
    conflicts: int
    mean_iou: float

    @property
    def total(self) -> torch.Tensor:
        return (self.bbox + self.distance + self.objectness + self.no_objectness + self.classes
                + self.uncertainty)

    def as_floats(self) -> dict:
        return {
            "bbox": float(self.bbox.detach()),
            "distance": float(self.distance.detach()),
            "objectness": float(self.objectness.detach()),
            "no_objectness": float(self.no_objectness.detach()),
            "class": float(self.classes.detach()),
            "uncertainty": float(self.uncertainty.detach()),
            "total": float(self.total.detach()),
            "assigned": self.assigned,
            "conflicts": self.conflicts,
            "mean_iou": self.mean_iou,
        }


def head_loss(
    y: torch.Tensor, truth: list, head: HeadConfig, weights: LossWeights | None = None,
) -> LossTerms:
    """The loss of the raw head output ``y`` ``[n, k (6 + C) (+ k), gh, gw]`` against
    ``truth`` (one :class:`ImageTruth` per image), each term divided by the images. (Under
    DDP each process divides by its own images and the gradients are averaged: the loss of
    the global batch.)"""
    weights = weights or LossWeights()
    n, _, gh, gw = y.shape
    if len(truth) != n:
        raise ValueError(f"{n} images but {len(truth)} ground truths")
    scale = 1.0 / max(n, 1)
    t = split_output(y.double(), head)
    dec = decode(y, head)
    dev = y.device
    owners, conflicts = assignments(head, truth, gh, gw)
    zero = y.new_zeros((), dtype=torch.float64)

    # Background: every predictor not assigned whose decoded box overlaps no ground truth
    # and no ignore region by more than the ignore IoU.
    background = torch.ones((n, head.predictors, gh, gw), dtype=torch.bool, device=dev)
    for b, p, i, j, _ in owners:
        background[b, p, i, j] = False
    with torch.no_grad():
        boxes = torch.stack([dec.x, dec.y, dec.w, dec.h], dim=-1)
        for b, image in enumerate(truth):
            gts = [o.bbox for o in image.objects] + list(image.ignore)
            if not gts:
                continue
            g = torch.tensor(gts, dtype=torch.float64, device=dev)
            iou = box_iou(boxes[b].unsqueeze(-2), g)  # [k, gh, gw, m]
            background[b] &= ~(iou > weights.ignore_iou).any(dim=-1)
    no_objectness = no_objectness_term(t[:, :, 5][background], weights, scale)

    if not owners:
        return LossTerms(zero, zero, zero, no_objectness, zero, zero, 0, conflicts, 0.0)
    bi, pi, ii, ji = (torch.tensor([o[q] for o in owners], device=dev) for q in range(4))
    objects = [o[4] for o in owners]
    pred_boxes = torch.stack(
        [dec.x[bi, pi, ii, ji], dec.y[bi, pi, ii, ji], dec.w[bi, pi, ii, ji], dec.h[bi, pi, ii, ji]],
        dim=-1,
    )
    targets = torch.tensor([o.bbox for o in objects], dtype=torch.float64, device=dev)
    bbox, iou = box_term(pred_boxes, targets, weights, scale)
    truth_d = torch.tensor([o.distance for o in objects], dtype=torch.float64, device=dev)
    predicted_d = dec.distance[bi, pi, ii, ji]
    distance = distance_term(predicted_d, truth_d, head.format, weights, scale)
    ts = log_variances(y.double(), head)
    uncertainty = zero
    if ts is not None:
        e = distance_error(head.format, predicted_d, truth_d)
        uncertainty = uncertainty_term(e, ts[bi, pi, ii, ji], weights, scale)
    objectness = objectness_term(t[bi, pi, 5, ii, ji], weights, scale)
    logits = t[bi, pi, 6:, ii, ji]
    classes = torch.tensor([o.class_index for o in objects], device=dev)
    class_loss = class_term(logits, classes, weights, scale)
    return LossTerms(
        bbox, distance, objectness, no_objectness, class_loss, uncertainty, len(owners), conflicts,
        float(iou.detach().mean()),
    )
