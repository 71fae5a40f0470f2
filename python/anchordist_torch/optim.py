"""The engine's Adam (``src/train/optim.rs``): bias-corrected moments, a linear warm-up,
an optional cosine decay to 1% of the rate, and weight decay decoupled from the gradient
(``x -= lr decay x``) on convolution weights only."""

from __future__ import annotations

import math

import torch

COSINE_FLOOR = 0.01


class EngineAdam(torch.optim.Optimizer):
    def __init__(self, named_parameters, lr=1e-4, betas=(0.9, 0.999), eps=1e-8,
                 weight_decay=5e-4, warmup_steps=100, cosine_steps=0):
        named = list(named_parameters)
        groups = [
            {"params": [p for n, p in named if n.endswith("conv.weight")], "decay": weight_decay},
            {"params": [p for n, p in named if not n.endswith("conv.weight")], "decay": 0.0},
        ]
        super().__init__(groups, dict(lr=lr, betas=betas, eps=eps))
        self.warmup_steps, self.cosine_steps = warmup_steps, cosine_steps
        self.step_count = 0

    def learning_rate(self) -> float:
        base = self.defaults["lr"]
        warm, end, step = self.warmup_steps, self.cosine_steps, self.step_count
        ramp = 1.0 if warm == 0 else min((step + 1) / warm, 1.0)
        decay = 1.0
        if end > warm and step >= warm:
            t = min((step - warm) / (end - warm), 1.0)
            decay = COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5 * (1.0 + math.cos(math.pi * t))
        return base * ramp * decay

    @torch.no_grad()
    def step(self, closure=None):
        lr = self.learning_rate()
        self.step_count += 1
        for group in self.param_groups:
            b1, b2 = group["betas"]
            c1 = 1.0 - b1**self.step_count
            c2 = 1.0 - b2**self.step_count
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["m"] = torch.zeros_like(p)
                    state["v"] = torch.zeros_like(p)
                m, v, g = state["m"], state["v"], p.grad
                m.mul_(b1).add_(g, alpha=1.0 - b1)
                v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
                update = lr * (m / c1) / ((v / c2).sqrt() + group["eps"]) + group["decay"] * lr * p
                p.sub_(update)

    def state_dict(self):
        state = super().state_dict()
        state["step_count"] = self.step_count
        return state

    def load_state_dict(self, state):
        self.step_count = state.pop("step_count", 0)
        super().load_state_dict(state)
