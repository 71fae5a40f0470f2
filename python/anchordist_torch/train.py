"""Data-parallel training of an anchordist model with ``torch.distributed``.

One process: ``python -m anchordist_torch.train --data D --config model.cfg --out RUN``.
Several (GPUs or CPU processes, one or more machines): launch the same command with
``torchrun`` (``torchrun --nproc_per_node 8 -m anchordist_torch.train ...``); NCCL on GPUs,
gloo on CPUs. ``--batch`` is per process; every step reads ``batch x processes`` frames of
one global order (a seeded permutation per epoch), each process its slice, and batch norm
normalises with the statistics of the whole global batch, so that N processes compute the
step of one process with N times the batch (checked by ``tests/test_ddp.py``).

Writes into RUN (rank 0): ``last.pt`` (model, optimiser, step; atomically, every
``--checkpoint-every`` steps and at the end; ``--resume`` continues from it exactly),
``model.safetensors`` (the engine's tensor names, the cfg and anchors in the metadata: ready
for ``anchordist import safetensors --weights RUN/model.safetensors --out model.adw``) and
``metrics.jsonl`` (one line per step: the loss terms and the learning rate).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.distributed as dist

from . import cfg as cfgmod
from . import data, loss, network, weights
from .optim import EngineAdam


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m anchordist_torch.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset root in KITTI layout")
    p.add_argument("--split", help="split file of the training frames (default: every frame)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--config", help="model .cfg: a fresh network")
    source.add_argument("--init", help="safetensors file to start from (its metadata's cfg)")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--batch", type=int, default=8, help="frames per process and step (8)")
    p.add_argument("--steps", type=int, help="stop after this many steps in all")
    p.add_argument("--epochs", type=int, default=1, help="epochs when --steps is not given (1)")
    p.add_argument("--lr", type=float, default=1e-4, help="learning rate (1e-4)")
    p.add_argument("--warmup", type=int, default=100, help="warm-up steps (100)")
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--cosine", action="store_true", help="decay the rate over the run")
    p.add_argument("--no-augment", action="store_true", help="no augmentation at all")
    p.add_argument("--flip", type=float, default=0.0, metavar="P",
                   help="share of frames mirrored, labels and camera with them (0)")
    p.add_argument("--zoom", type=float, default=1.0, metavar="S",
                   help="frames seen through a lens of up to S times or 1/S of their focal "
                        "length, horizon kept (1: off; needs reference_focal in the head)")
    p.add_argument("--zoom-p", type=float, default=0.5, metavar="P", help="share of frames zoomed (0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint-every", type=int, default=100)
    p.add_argument("--resume", action="store_true", help="continue RUN/last.pt")
    p.add_argument("--force", action="store_true",
                   help="start afresh in a run folder that already holds a run")
    p.add_argument("--threads", type=int, help="CPU threads per process")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--local-batch-norm", action="store_true",
                   help="batch statistics of each process's own frames (as PyTorch's "
                        "BatchNorm2d under DDP): less communication, but not the step of "
                        "one process with the whole batch")
    args = p.parse_args(argv)
    if args.batch < 1 or (args.steps is not None and args.steps < 0) or args.epochs < 1:
        p.error("--batch and --epochs must be at least 1, --steps at least 0")
    if not (args.lr > 0 and np.isfinite(args.lr)):
        p.error("--lr must be finite and positive")
    if not (0.0 <= args.flip <= 1.0 and 0.0 <= args.zoom_p <= 1.0):
        p.error("--flip and --zoom-p must be in [0, 1]")
    if not 1.0 <= args.zoom <= 4.0:
        p.error("--zoom must be in [1, 4]")
    return args


class Context:
    """Rank, world size and device of this process."""

    def __init__(self, device: str):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        cuda = torch.cuda.is_available() if device == "auto" else device == "cuda"
        self.device = torch.device(f"cuda:{self.local_rank}" if cuda else "cpu")
        self.bn_group = None
        if self.world > 1:
            if cuda:
                torch.cuda.set_device(self.device)
            dist.init_process_group("nccl" if cuda else "gloo")
            # Batch norm's statistics on a group of their own, apart from DDP's gradients.
            self.bn_group = dist.new_group()

    @property
    def main(self) -> bool:
        return self.rank == 0

    def close(self):
        if self.world > 1:
            dist.destroy_process_group()


def epoch_order(frames: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(frames)


def global_batch(order, step_in_epoch, batch, world):
    g = batch * world
    return order[step_in_epoch * g : (step_in_epoch + 1) * g]


def atomic_save(obj, path):
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def main(argv=None):
    try:
        run(parse_args(argv))
    except (OSError, cfgmod.ConfigError, data.DataError, KeyError, ValueError) as e:
        sys.exit(f"error: {e}")


def run(args):
    ctx = Context(args.device)
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // int(
        os.environ.get("LOCAL_WORLD_SIZE", "1"))))
    torch.manual_seed(args.seed)
    if args.init:
        net = weights.load(args.init)
    else:
        with open(args.config, encoding="utf-8") as f:
            net = network.Network(cfgmod.parse(f.read()))
        network.initialise(net, args.seed)
    config = net.config
    if config.head is None:
        sys.exit(f"error: {args.config or args.init}: the configuration has no [anchor_distance] head")
    if args.zoom > 1.0 and args.zoom_p > 0.0 and not args.no_augment and config.head.reference_focal is None:
        raise SystemExit("error: --zoom needs a head with canonical distances (reference_focal): "
                         "a zoomed object looks nearer while its labelled distance stays")
    dataset = data.KittiDataset(args.data, config.head, config.width, config.height, args.split)
    per_epoch = len(dataset) // (args.batch * ctx.world)
    if per_epoch == 0:
        sys.exit(f"error: {len(dataset)} frames make no global batch of {args.batch * ctx.world}")
    total = args.steps if args.steps is not None else per_epoch * args.epochs
    net.to(ctx.device)
    optimiser = EngineAdam(net.named_engine_tensors(trainable_only=True), lr=args.lr,
                           weight_decay=args.weight_decay, warmup_steps=args.warmup,
                           cosine_steps=total if args.cosine else 0)
    os.makedirs(args.out, exist_ok=True)
    last = os.path.join(args.out, "last.pt")
    step = 0
    if not args.resume and not args.force and os.path.exists(last):
        raise FileExistsError(f"{last} exists: continue it with --resume or start afresh with --force")
    if args.force and not args.resume and ctx.main:
        for name in ("last.pt", "metrics.jsonl", "model.safetensors"):
            if os.path.exists(os.path.join(args.out, name)):
                os.remove(os.path.join(args.out, name))
    if args.resume:
        if not os.path.exists(last):
            raise FileNotFoundError(f"--resume: {last} does not exist")
        state = torch.load(last, map_location=ctx.device, weights_only=False)
        net.load_engine_state(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        step = state["step"]
    if ctx.world > 1:
        net.set_sync_batch_norm(not args.local_batch_norm, ctx.bn_group)
        model = torch.nn.parallel.DistributedDataParallel(
            net, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
            forward_sync_buffers=False,
        )
    else:
        model = net
    augment = None if args.no_augment else data.Augment(flip=args.flip, zoom=(args.zoom_p, args.zoom))
    metrics = open(os.path.join(args.out, "metrics.jsonl"), "a", encoding="utf-8") if ctx.main else None

    def checkpoint():
        if ctx.main:
            atomic_save({"model": net.engine_state(), "optimiser": optimiser.state_dict(),
                         "step": step, "config": config.text}, last)

    net.train()
    started = time.time()
    while step < total:
        epoch, within = divmod(step, per_epoch)
        ids = global_batch(epoch_order(len(dataset), args.seed, epoch), within, args.batch, ctx.world)
        mine = ids[ctx.rank * args.batch : (ctx.rank + 1) * args.batch]
        # Each frame's augmentation is drawn from its own generator, the same whichever
        # process reads it.
        samples = [dataset.sample(int(i), augment, np.random.default_rng([args.seed, epoch, int(i)]))
                   for i in mine]
        images, truth = data.collate(samples)
        images = images.to(ctx.device)
        terms = loss.head_loss(model(images), truth, config.head)
        total_loss = terms.total
        finite = torch.tensor(float(torch.isfinite(total_loss.detach())), device=ctx.device)
        if ctx.world > 1:
            # Every process stops together, so that none waits for the others' gradients.
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        if not finite.item():
            checkpoint()
            sys.exit(f"error: step {step}: the loss is not finite ({terms.as_floats()}); "
                     f"{last} holds the last good state")
        optimiser.zero_grad(set_to_none=True)
        total_loss.backward()
        lr = optimiser.learning_rate()
        optimiser.step()
        step += 1
        if metrics:
            line = {"step": step, "epoch": epoch, "lr": lr, **terms.as_floats(),
                    "seconds": round(time.time() - started, 3)}
            metrics.write(json.dumps(line) + "\n")
            metrics.flush()
        if step % args.checkpoint_every == 0:
            checkpoint()
    checkpoint()
    if ctx.main:
        weights.export(net.cpu(), os.path.join(args.out, "model.safetensors"))
        print(json.dumps({"steps": step, "processes": ctx.world,
                          "seconds": round(time.time() - started, 3)}))
    ctx.close()


if __name__ == "__main__":
    main()
