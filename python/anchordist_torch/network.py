"""The network of a model configuration as a ``torch.nn.Module`` (``src/network``,
``src/layers``, ``kernels/src``), with the engine's tensor names.

- convolution: bias only without batch norm; batch norm as ``src/layers/batch_norm.rs``:
  epsilon 1e-5, momentum 0.1, batch statistics (biased variance) in training, running
  statistics (updated with the unbiased variance) at inference: PyTorch's ``BatchNorm2d``;
  with ``sync`` set (data-parallel training), the batch statistics are those of the whole
  global batch, reduced over the process group, as one process with the whole batch has them;
- leaky ReLU of slope 0.1;
- max pool with Darknet's padding: ``size - 1`` in all, ``(size - 1) // 2`` before;
- reorg: Darknet's permutation (``kernels/src/reorg.rs``, which is not a space-to-depth) or
  the plain space-to-depth (``pixel_unshuffle``);
- route: concatenation over channels; global average pool; softmax over channels.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import cfg as cfgmod

BN_EPS = 1e-5
BN_MOMENTUM = 0.1


def darknet_reorg_indices(c: int, h: int, w: int, s: int) -> np.ndarray:
    """For one image ``[c, h, w]``, the input index of every output value of Darknet's reorg
    (``source_indices`` of ``kernels/src/reorg.rs``, its loop vectorised)."""
    out_c = c // (s * s)
    k, j, i = np.meshgrid(np.arange(c), np.arange(h), np.arange(w), indexing="ij")
    in_index = i + w * (j + h * k)
    c2 = k % out_c
    offset = k // out_c
    w2 = i * s + offset % s
    h2 = j * s + offset // s
    out_index = w2 + w * s * (h2 + h * s * c2)
    src = np.empty(c * h * w, dtype=np.int64)
    src[in_index.ravel()] = out_index.ravel()
    return src


class Reorg(nn.Module):
    def __init__(self, stride: int, kind: str):
        super().__init__()
        self.stride, self.kind = stride, kind
        self._plans = {}

    def forward(self, x):
        n, c, h, w = x.shape
        s = self.stride
        if self.kind == "space_to_depth":
            return F.pixel_unshuffle(x, s)
        key = (c, h, w, x.device)
        if key not in self._plans:
            self._plans[key] = torch.from_numpy(darknet_reorg_indices(c, h, w, s)).to(x.device)
        y = x.reshape(n, c * h * w).index_select(1, self._plans[key])
        return y.reshape(n, c * s * s, h // s, w // s)


class MaxPool(nn.Module):
    def __init__(self, size: int, stride: int):
        super().__init__()
        self.size, self.stride = size, stride

    def _pad(self, x):
        pad = self.size - 1
        before = pad // 2
        if pad:
            x = F.pad(x, (before, pad - before, before, pad - before), value=float("-inf"))
        return x

    def forward(self, x, decided_by=None):
        """With ``decided_by`` (another implementation's input to this layer), each window
        takes the position of that input's maximum (the first of equals, in scan order)."""
        x = self._pad(x)
        if decided_by is None:
            return F.max_pool2d(x, self.size, self.stride)
        _, index = F.max_pool2d(self._pad(decided_by), self.size, self.stride, return_indices=True)
        n, c, oh, ow = index.shape
        return x.flatten(2).gather(2, index.flatten(2)).view(n, c, oh, ow)


class _GroupSum(torch.autograd.Function):
    """A sum over the process group, differentiable: the gradient is summed the same way."""

    @staticmethod
    def forward(ctx, t, group):
        ctx.group = group
        t = t.clone()
        torch.distributed.all_reduce(t, group=group)
        return t

    @staticmethod
    def backward(ctx, g):
        g = g.clone()
        torch.distributed.all_reduce(g, group=ctx.group)
        return g, None


class BatchNorm(nn.BatchNorm2d):
    """``BatchNorm2d`` whose training statistics are summed in f64, as the engine's are
    (``channel_stats`` in ``kernels/src/batch_norm.rs``), and, with ``sync`` set, over the
    whole process group, so that data-parallel training normalises as one process with the
    global batch would."""

    def __init__(self, channels):
        super().__init__(channels, eps=BN_EPS, momentum=BN_MOMENTUM)
        self.sync = False
        self.group = None  # the process group of `sync` (None: the default group)

    def forward(self, x):
        if not self.training:
            return super().forward(x)
        n, c, h, w = x.shape
        x64 = x.double()
        # Centred on one value per channel, as the engine's sums are, so that E[x^2] - E[x]^2
        # does not cancel.
        centre = x64[0, :, 0, 0].detach()
        if self.sync:
            # One centre for the whole group: the mean of every process's.
            centre = centre.clone()
            torch.distributed.all_reduce(centre, group=self.group)
            centre /= torch.distributed.get_world_size(self.group)
        d = x64 - centre[None, :, None, None]
        local = torch.stack(
            [
                d.sum(dim=(0, 2, 3)),
                (d * d).sum(dim=(0, 2, 3)),
                torch.full((c,), float(n * h * w), dtype=torch.float64, device=x.device),
            ]
        )
        if self.sync:
            local = _GroupSum.apply(local, self.group)
        count = local[2]
        shift = local[0] / count
        mean64 = centre + shift
        var64 = (local[1] / count - shift * shift).clamp_min(0.0)
        with torch.no_grad():
            unbias = torch.where(count > 1, count / (count - 1), torch.ones_like(count))
            m = self.momentum
            self.running_mean.copy_((1 - m) * self.running_mean.double() + m * mean64)
            self.running_var.copy_((1 - m) * self.running_var.double() + m * var64 * unbias)
            self.num_batches_tracked += 1
        inv = torch.rsqrt(var64 + self.eps)
        a = (inv * self.weight.double()).to(x.dtype)
        b = (self.bias.double() - mean64 * inv * self.weight.double()).to(x.dtype)
        return x * a[None, :, None, None] + b[None, :, None, None]


class ConvBlock(nn.Module):
    def __init__(self, in_channels: int, spec: cfgmod.Conv):
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels, spec.filters, spec.size, spec.stride, spec.pad, bias=not spec.batch_norm
        )
        self.bn = BatchNorm(spec.filters) if spec.batch_norm else None
        self.leaky = spec.activation == "leaky"

    def forward(self, x, decided_by=None):
        """With ``decided_by`` (another implementation's output of this layer), the leaky
        ReLU takes each value's slope from the sign of that output."""
        y = self.conv(x)
        if self.bn is not None:
            y = self.bn(y)
        if not self.leaky:
            return y
        if decided_by is None:
            return F.leaky_relu(y, cfgmod.LEAKY_SLOPE)
        return torch.where(decided_by > 0, y, y * cfgmod.LEAKY_SLOPE)


class Route(nn.Module):
    def __init__(self, sources):
        super().__init__()
        self.sources = sources

    def forward(self, outputs):
        return torch.cat([outputs[s] for s in self.sources], dim=1)


class AvgPool(nn.Module):
    def forward(self, x):
        return x.mean(dim=(2, 3), keepdim=True)


class Softmax(nn.Module):
    def forward(self, x):
        return torch.softmax(x, dim=1)


class Network(nn.Module):
    """The layers of a :class:`~anchordist_torch.cfg.ModelConfig`, run in order."""

    def __init__(self, config: cfgmod.ModelConfig):
        super().__init__()
        self.config = config
        self.names = list(config.names)
        layers = []
        channels = []
        for index, spec in enumerate(config.layers):
            c_in = channels[-1] if channels else config.channels
            if isinstance(spec, cfgmod.Conv):
                layer, c_out = ConvBlock(c_in, spec), spec.filters
            elif isinstance(spec, cfgmod.MaxPool):
                layer, c_out = MaxPool(spec.size, spec.stride), c_in
            elif isinstance(spec, cfgmod.Reorg):
                layer, c_out = Reorg(spec.stride, spec.kind), c_in * spec.stride**2
            elif isinstance(spec, cfgmod.Route):
                sources = cfgmod.resolve_route(index, spec.layers)
                layer, c_out = Route(sources), sum(channels[s] for s in sources)
            elif isinstance(spec, cfgmod.AvgPool):
                layer, c_out = AvgPool(), c_in
            else:
                layer, c_out = Softmax(), c_in
            layers.append(layer)
            channels.append(c_out)
        self.layers = nn.ModuleList(layers)

    def forward(self, x, decided_by=None):
        """The output. With ``decided_by``, every layer's output of the same forward by
        another implementation (the engine's ``debug dump``), each leaky ReLU's slope and
        each max pool's position are those that implementation chose: a value within
        rounding of a kink then cannot send a gradient another way, so that the backward
        passes can be compared on their own."""
        outputs = []
        for i, layer in enumerate(self.layers):
            if isinstance(layer, Route):
                y = layer(outputs)
            else:
                source = outputs[-1] if outputs else x
                if decided_by is None:
                    y = layer(source)
                elif isinstance(layer, ConvBlock):
                    y = layer(source, decided_by[i])
                elif isinstance(layer, MaxPool):
                    y = layer(source, decided_by[i - 1] if i > 0 else x)
                else:
                    y = layer(source)
            outputs.append(y)
        return outputs[-1]

    def set_sync_batch_norm(self, sync: bool, group=None):
        """Batch statistics over the process group ``group`` (data-parallel training)."""
        for m in self.modules():
            if isinstance(m, BatchNorm):
                m.sync, m.group = sync, group

    def named_engine_tensors(self, trainable_only=False):
        """``[(engine name, tensor)]`` in the engine's order (``Network::named_tensors``):
        ``{layer}.conv.weight``, ``.conv.bias``, ``.bn.weight``, ``.bn.bias``,
        ``.bn.running_mean``, ``.bn.running_var``."""
        out = []
        for name, layer in zip(self.names, self.layers):
            if not isinstance(layer, ConvBlock):
                continue
            out.append((f"{name}.conv.weight", layer.conv.weight))
            if layer.conv.bias is not None:
                out.append((f"{name}.conv.bias", layer.conv.bias))
            if layer.bn is not None:
                out.append((f"{name}.bn.weight", layer.bn.weight))
                out.append((f"{name}.bn.bias", layer.bn.bias))
                if not trainable_only:
                    out.append((f"{name}.bn.running_mean", layer.bn.running_mean))
                    out.append((f"{name}.bn.running_var", layer.bn.running_var))
        return out

    def engine_state(self) -> dict:
        """Every tensor of the model by its engine name, detached, on the CPU, in f32."""
        return {n: t.detach().cpu().float().contiguous() for n, t in self.named_engine_tensors()}

    def load_engine_state(self, tensors: dict, exact=True):
        """Copies tensors named as the engine names them, checking names and shapes."""
        mine = self.named_engine_tensors()
        names = {n for n, _ in mine}
        for n, t in mine:
            if n not in tensors:
                raise KeyError(f"tensor {n} {list(t.shape)} is missing")
            v = tensors[n]
            if tuple(v.shape) != tuple(t.shape):
                raise ValueError(f"tensor {n}: expected shape {list(t.shape)}, found {list(v.shape)}")
            with torch.no_grad():
                t.copy_(v.to(t.dtype))
        extra = [n for n in tensors if n not in names]
        if exact and extra:
            raise KeyError(f"{len(extra)} tensors the network does not have, e.g. {extra[0]}")


def initialise(net: Network, seed: int, output_gain: float = 0.1):
    """He-normal convolutions, identity batch norms, and a last convolution scaled by
    ``output_gain`` so that early outputs stay near zero, as ``Network::new`` starts (the
    values differ: the engine's generator is its own)."""
    g = torch.Generator().manual_seed(seed)
    convs = [m for m in net.layers if isinstance(m, ConvBlock)]
    with torch.no_grad():
        for i, block in enumerate(convs):
            w = block.conv.weight
            fan_in = w.shape[1] * w.shape[2] * w.shape[3]
            gain = output_gain if i == len(convs) - 1 else 1.0
            w.copy_(torch.randn(w.shape, generator=g) * (gain * (2.0 / fan_in) ** 0.5))
            if block.conv.bias is not None:
                block.conv.bias.zero_()
            if block.bn is not None:
                block.bn.reset_parameters()
                block.bn.reset_running_stats()
