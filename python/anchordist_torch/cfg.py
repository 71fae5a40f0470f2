"""Model configurations in anchordist's Darknet-style ``.cfg`` text (``src/config``).

The text is read as the Rust parser reads it: ``[section]`` headers, ``key=value`` lines,
whole-line ``#`` and ``;`` comments. The layer sections are those the engine reads
(``[convolutional]``/``[conv]``, ``[maxpool]``/``[max]``, ``[route]``, ``[reorg]``,
``[avgpool]``/``[avg]``, ``[softmax]``/``[soft]``), Darknet's ``[region]`` and ``[cost]`` are
kept out of the network, and ``[anchor_distance]`` is the head. The Rust side checks every
limit and reports errors by line; this reader checks what it needs to build the same network
and raises :class:`ConfigError` naming the line otherwise. Layer names, which the tensor names
start with, follow the engine's rule: the names of the detector (with or without passthrough)
or of darknet19's classifier when the topology is theirs, else ``layers.{i}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

LEAKY_SLOPE = 0.1
DETECTOR_STRIDE = 32

FORMATS = ("normal", "log", "squared")


class ConfigError(ValueError):
    """A configuration text this package cannot build a network from."""


@dataclass(frozen=True)
class Conv:
    filters: int
    size: int
    stride: int
    pad: int
    batch_norm: bool
    activation: str  # "leaky" or "linear"


@dataclass(frozen=True)
class MaxPool:
    size: int
    stride: int


@dataclass(frozen=True)
class Reorg:
    stride: int
    kind: str  # "darknet" or "space_to_depth"


@dataclass(frozen=True)
class Route:
    layers: tuple  # as written: negative counts back from the route


@dataclass(frozen=True)
class AvgPool:
    pass


@dataclass(frozen=True)
class Softmax:
    pass


@dataclass
class HeadConfig:
    """The ``[anchor_distance]`` section (``HeadConfig`` in ``src/config/model.rs``)."""

    format: str
    anchor_distances: list
    prior_boxes: list  # k pairs [w, h], relative to the image
    classes: list
    assignment: str = "anchor_distance"  # or "box_iou"
    distance_prior: str = "anchor"  # "anchor", "none" or "box_mean"
    box_mean_distances: list | None = None
    distance_to: str = "bottom"  # or "centre"
    reference_focal: float | None = None
    # A distance log-variance per predictor, in k channels after every predictor's block.
    distance_uncertainty: bool = False

    @property
    def predictors(self) -> int:
        return len(self.anchor_distances)

    @property
    def score_channels(self) -> int:
        return len(self.classes) if len(self.classes) > 1 else 0

    @property
    def values_per_predictor(self) -> int:
        return 6 + self.score_channels

    @property
    def output_channels(self) -> int:
        return self.predictors * (self.values_per_predictor + int(self.distance_uncertainty))

    def log_variance_channel(self, p: int):
        """The channel of predictor p's distance log-variance, or None without them."""
        if not self.distance_uncertainty:
            return None
        return self.predictors * self.values_per_predictor + p

    def distance_prior_of(self, p: int) -> float:
        if self.distance_prior == "anchor":
            return self.anchor_distances[p]
        if self.distance_prior == "none":
            return 1.0
        return self.box_mean_distances[p]

    def distance_scale(self, focal: float) -> float:
        """Metric distances times this are the network's, for a camera of ``fy / height``
        ``focal`` (``HeadConfig::distance_scale``)."""
        if self.reference_focal is not None and focal > 0.0 and math.isfinite(focal):
            return self.reference_focal / focal
        return 1.0


@dataclass
class ModelConfig:
    width: int
    height: int
    channels: int
    layers: list  # layer specs
    names: list  # one per layer
    head: HeadConfig | None
    text: str = field(repr=False, default="")


LAYER_SECTIONS = {
    "convolutional": "convolutional",
    "conv": "convolutional",
    "maxpool": "maxpool",
    "max": "maxpool",
    "route": "route",
    "reorg": "reorg",
    "avgpool": "avgpool",
    "avg": "avgpool",
    "softmax": "softmax",
    "soft": "softmax",
}
OUTPUT_SECTIONS = ("region", "cost")


def parse_sections(text: str):
    """``[(name, line, {key: (value, line)})]`` in order, as ``src/config/cfg.rs`` reads."""
    sections = []
    for number, raw in enumerate(text.split("\n"), start=1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                raise ConfigError(f"line {number}: expected a [section] header, got {line!r}")
            sections.append((line[1:-1].strip(), number, {}))
            continue
        if "=" not in line:
            raise ConfigError(f"line {number}: expected key=value, got {line!r}")
        if not sections:
            raise ConfigError(f"line {number}: key before any [section]")
        key, value = (t.strip() for t in line.split("=", 1))
        entries = sections[-1][2]
        if key in entries:
            raise ConfigError(f"line {number}: key {key!r} given twice")
        entries[key] = (value, number)
    return sections


def _int(entries, key, default=None, section="", line=0):
    if key not in entries:
        if default is None:
            raise ConfigError(f"line {line}, [{section}]: missing key {key!r}")
        return default
    value, number = entries[key]
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"line {number}, [{section}] key {key!r}: expected an integer, got {value!r}")


def _floats(entries, key, section, line):
    if key not in entries:
        raise ConfigError(f"line {line}, [{section}]: missing key {key!r}")
    value, number = entries[key]
    try:
        return [float(t) for t in value.split(",")]
    except ValueError:
        raise ConfigError(f"line {number}, [{section}] key {key!r}: expected numbers, got {value!r}")


def _read_head(entries, line) -> HeadConfig:
    s = "anchor_distance"
    k = _int(entries, "k", section=s, line=line)
    fmt = entries.get("format", (None, line))[0]
    if fmt not in FORMATS:
        raise ConfigError(f"line {line}, [{s}] key 'format': expected one of {FORMATS}, got {fmt!r}")
    anchors = _floats(entries, "anchor_distances", s, line)
    flat = _floats(entries, "prior_boxes", s, line)
    if len(anchors) != k or len(flat) != 2 * k:
        raise ConfigError(f"line {line}, [{s}]: k = {k} needs k anchor distances and k prior boxes")
    classes = [c.strip() for c in entries.get("classes", ("Car", line))[0].split(",")]
    prior = entries.get("distance_prior", ("anchor", line))[0]
    box_mean = _floats(entries, "box_mean_distances", s, line) if prior == "box_mean" else None
    focal = entries.get("reference_focal")
    if entries.get("box_3d", ("0", line))[0] != "0":
        raise ConfigError(
            f"line {line}, [{s}] key 'box_3d': the 3D-projection head is not supported by the twin"
        )
    return HeadConfig(
        format=fmt,
        anchor_distances=anchors,
        prior_boxes=[[flat[2 * i], flat[2 * i + 1]] for i in range(k)],
        classes=classes,
        assignment=entries.get("assignment", ("anchor_distance", line))[0],
        distance_prior=prior,
        box_mean_distances=box_mean,
        distance_to=entries.get("distance_to", ("bottom", line))[0],
        reference_focal=float(focal[0]) if focal else None,
        distance_uncertainty=entries.get("distance_uncertainty", ("0", line))[0] == "1",
    )


def parse(text: str) -> ModelConfig:
    """A model configuration from cfg text."""
    sections = parse_sections(text)
    if not sections or sections[0][0] not in ("net", "network"):
        raise ConfigError("line 1: a model configuration starts with [net]")
    _, net_line, net = sections[0]
    width = _int(net, "width", section="net", line=net_line)
    height = _int(net, "height", section="net", line=net_line)
    channels = _int(net, "channels", section="net", line=net_line)
    layers = []
    head = None
    for name, line, entries in sections[1:]:
        if name in OUTPUT_SECTIONS:
            continue
        if name == "anchor_distance":
            head = _read_head(entries, line)
            continue
        kind = LAYER_SECTIONS.get(name)
        if kind is None:
            raise ConfigError(f"line {line}: unknown section [{name}]")
        if kind == "convolutional":
            size = _int(entries, "size", 1, name, line)
            if "pad" in entries:
                pad = size // 2 if entries["pad"][0] == "1" else 0
            else:
                pad = _int(entries, "padding", 0, name, line)
            if entries.get("groups", ("1", 0))[0] != "1":
                raise ConfigError(f"line {line}: grouped convolutions are not supported")
            activation = entries.get("activation", (None, line))[0]
            if activation not in ("leaky", "linear"):
                raise ConfigError(f"line {line}, [{name}] key 'activation': expected leaky or linear")
            layers.append(
                Conv(
                    filters=_int(entries, "filters", section=name, line=line),
                    size=size,
                    stride=_int(entries, "stride", 1, name, line),
                    pad=pad,
                    batch_norm=entries.get("batch_normalize", ("0", 0))[0] == "1",
                    activation=activation,
                )
            )
        elif kind == "maxpool":
            stride = _int(entries, "stride", 1, name, line)
            layers.append(MaxPool(size=_int(entries, "size", stride, name, line), stride=stride))
        elif kind == "reorg":
            layers.append(
                Reorg(
                    stride=_int(entries, "stride", 1, name, line),
                    kind=entries.get("kind", ("darknet", 0))[0],
                )
            )
        elif kind == "route":
            value = entries.get("layers", (None, line))[0]
            if value is None:
                raise ConfigError(f"line {line}, [route]: missing key 'layers'")
            layers.append(Route(layers=tuple(int(t) for t in value.split(","))))
        elif kind == "avgpool":
            layers.append(AvgPool())
        else:
            layers.append(Softmax())
    if not layers:
        raise ConfigError(f"line {net_line}: the network has no layers")
    return ModelConfig(width, height, channels, layers, layer_names(layers), head, text)


def resolve_route(index: int, sources) -> list:
    """Absolute indices of a route's sources."""
    return [s + index if s < 0 else s for s in sources]


# darknet19's 18 convolutions and 5 max pools: (filters, size); filters 0 marks a 2x2/2 pool.
DARKNET19 = [
    (32, 3), (0, 2), (64, 3), (0, 2), (128, 3), (64, 1), (128, 3), (0, 2), (256, 3), (128, 1),
    (256, 3), (0, 2), (512, 3), (256, 1), (512, 3), (256, 1), (512, 3), (0, 2), (1024, 3),
    (512, 1), (1024, 3), (512, 1), (1024, 3),
]
STRIDE16_FEATURES = 16


def scaled_width(filters: int, multiplier: float) -> int:
    """``filters * multiplier`` rounded half away from zero in f32, at least 1."""
    import numpy as np

    return max(int(np.floor(np.float32(filters) * np.float32(multiplier) + np.float32(0.5))), 1)


def _leaky_bn(filters, size):
    return Conv(filters, size, 1, size // 2, True, "leaky")


def _backbone(m):
    layers, names, convs = [], [], 0
    for i, (filters, size) in enumerate(DARKNET19):
        if filters == 0:
            layers.append(MaxPool(size, 2))
            names.append(f"backbone.pool{i}")
        else:
            layers.append(_leaky_bn(scaled_width(filters, m), size))
            names.append(f"backbone.{convs}")
            convs += 1
    return layers, names


def detector_layers(multiplier=1.0, output_channels=6, passthrough=False):
    """The layers and names of ``NetworkSpec::detector`` (``src/network/spec.rs``)."""
    layers, names = _backbone(multiplier)
    for i in (0, 1):
        layers.append(_leaky_bn(scaled_width(1024, multiplier), 3))
        names.append(f"head.{i}")
    if passthrough:
        layers += [
            Route((STRIDE16_FEATURES,)),
            _leaky_bn(scaled_width(64, multiplier), 1),
            Reorg(2, "darknet"),
            Route((-1, -4)),
        ]
        names += ["passthrough.route", "passthrough.conv", "passthrough.reorg", "passthrough.concat"]
    layers.append(_leaky_bn(scaled_width(1024, multiplier), 3))
    names.append("head.2")
    layers.append(Conv(output_channels, 1, 1, 0, False, "linear"))
    names.append("head.3")
    return layers, names


def classifier_layers(classes=1000, multiplier=1.0):
    layers, names = _backbone(multiplier)
    layers += [Conv(classes, 1, 1, 0, False, "linear"), AvgPool(), Softmax()]
    names += ["classifier", "classifier.avgpool", "classifier.softmax"]
    return layers, names


def _same_topology(a, b) -> bool:
    if len(a) != len(b):
        return False
    for i, (x, y) in enumerate(zip(a, b)):
        if type(x) is not type(y):
            return False
        if isinstance(x, Route):
            if resolve_route(i, x.layers) != resolve_route(i, y.layers):
                return False
        elif isinstance(x, Conv):
            if (x.size, x.stride, x.pad, x.batch_norm, x.activation) != (
                y.size, y.stride, y.pad, y.batch_norm, y.activation,
            ):
                return False
        elif x != y:
            return False
    return True


def layer_names(layers) -> list:
    """The engine's names of a cfg's layers (``layer_names`` in ``src/config/model.rs``)."""
    for template, names in (
        detector_layers(passthrough=False),
        detector_layers(passthrough=True),
        classifier_layers(),
    ):
        if _same_topology(template, layers):
            return names
    return [f"layers.{i}" for i in range(len(layers))]
