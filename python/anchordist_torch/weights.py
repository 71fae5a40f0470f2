"""Models to and from safetensors files with the engine's tensor names and, in the metadata,
the model's configuration (``config``, cfg text) and its anchors (``anchors``, JSON): what
``anchordist export safetensors`` writes and ``anchordist import safetensors --weights F
--out M.adw`` reads without anything else."""

from __future__ import annotations

import json

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from . import cfg as cfgmod
from .network import Network


def anchors_json(head: cfgmod.HeadConfig) -> str:
    return json.dumps(
        [
            {"distance": d, "prior_box": list(b)}
            for d, b in zip(head.anchor_distances, head.prior_boxes)
        ]
    )


def export(net: Network, path: str):
    """Writes ``net`` with its configuration text (atomically: a temporary file renamed)."""
    import os

    metadata = {"format": "anchordist", "config": net.config.text}
    if net.config.head is not None:
        metadata["anchors"] = anchors_json(net.config.head)
    tmp = f"{path}.tmp{os.getpid()}"
    save_file(net.engine_state(), tmp, metadata=metadata)
    os.replace(tmp, path)


def read(path: str):
    """``(tensors, metadata)`` of a safetensors file."""
    with safe_open(path, framework="pt") as f:
        metadata = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    return tensors, metadata


def load(path: str, config_text: str | None = None) -> Network:
    """The network of a safetensors file: its own configuration, or ``config_text``."""
    tensors, metadata = read(path)
    text = config_text if config_text is not None else metadata.get("config")
    if text is None:
        raise ValueError(f"{path} has no `config` in its metadata; pass the configuration text")
    net = Network(cfgmod.parse(text))
    net.load_engine_state(tensors)
    return net
