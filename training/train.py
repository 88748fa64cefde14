"""``e3grasp train``: the E3GNet trainer (CPU, CUDA, and torchrun DDP on gloo or NCCL).

One step: a batch of views → ``build_input`` → ``forward_dense`` → ``forward_regions`` on K regions per
view sampled around the ground truth (``training/targets.py``) → losses (``training/losses.py``) →
AdamW with warm-up + cosine decay. Targets are built in the DataLoader workers; every per-view random
choice comes from ``numpy.random.default_rng((seed, epoch, index))``, so a run is deterministic for a
seed, whatever the number of workers, and a resumed run picks up exactly where it stopped.

Checkpoints never pickle (``training/checkpoint.py``): ``RUN/checkpoint.safetensors`` holds the model and
AdamW tensors, ``RUN/state.json`` the step counters, schedule and arguments; both are replaced atomically.
Metrics go to ``RUN/metrics.jsonl`` (one JSON object per logged step). Views: ``training/views.py``.

Example:
    e3grasp train --data data/synth --out runs/s0 --variant s0 --size 320x180 --batch 8 --max-minutes 60
    torchrun --nproc-per-node 2 -m training.train --data toy:64 --out runs/ddp --variant tiny --steps 20
"""

from __future__ import annotations

import os

# Spinning OpenMP threads make a shared 2-core box several times slower (measured: BN + depthwise conv
# 130 ms with 2 spinning threads vs 19 ms passive, ~6x on a whole S0 step); libgomp reads this when torch
# loads it, so it must be set before the torch import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader

from model.config import E3GNetConfig
from model.e3gnet import E3GNet
from model.preprocess import build_input
from training.augment import AugmentConfig
from training.checkpoint import METRICS, STATE, load_checkpoint, save_checkpoint, saved_reparameterized
from training.losses import LossWeights, dense_losses, region_losses, total_loss
from training.targets import TargetConfig
from training.views import TrainViews, ViewSource, epoch_views, open_source

# Progress-bar labels of the loss terms.
SHORT = {"heatmap": "heat", "theta_cls": "θcls", "theta_offset": "θoff", "width": "w", "depth": "z", "rotation": "rot"}
SHORT.update({"refine_width": "r_w", "refine_theta": "r_θ", "refine_offset": "r_xyz"})


# ---------------------------------------------------------------------------------------------- model step
class TrainStep(nn.Module):
    """The whole training forward (dense + regions + losses) as one module, so DDP can wrap it."""

    def __init__(self, net: E3GNet, weights: LossWeights) -> None:
        super().__init__()
        self.net, self.weights = net, weights

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg = self.net.config
        x = build_input(batch["rgb"], batch["depth"], batch["intrinsics"], cfg.input)
        dense = self.net.forward_dense(x)
        regional = self.net.forward_regions(
            dense["features"],
            batch["depth"],
            batch["region_uv"],
            batch["region_z"],
            batch["region_theta"],
            batch["intrinsics"][:, 0],
            scale=batch["region_scale"],
        )
        terms = {**dense_losses(dense, batch, cfg), **region_losses(regional, batch, cfg)}
        return total_loss(terms, self.weights), terms


def build_optimizer(net: nn.Module, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW; no weight decay on BatchNorm parameters and biases (the usual practice)."""
    decay, no_decay = [], []
    for _, p in sorted(net.named_parameters()):
        (no_decay if p.ndim <= 1 else decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr, betas=(0.9, 0.999))


def lr_at(step: int, total: int, base_lr: float, warmup: int, progress: float | None = None) -> float:
    """Linear warm-up, then cosine decay to 2 % of the base rate.

    ``progress`` in [0, 1] overrides the step-based position in the cosine (time-budgeted runs).
    """
    if step < warmup:
        return base_lr * (step + 1) / warmup
    if progress is None:
        progress = (step - warmup) / max(1, total - warmup)
    progress = min(1.0, max(0.0, progress))
    return base_lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress)))


# ---------------------------------------------------------------------------------------------- CLI
def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="e3grasp train", description="Train E3GNet.")
    p.add_argument("--data", required=True, help="dataset directory (GraspNet layout) or toy:N")
    p.add_argument("--out", required=True, help="run directory (checkpoints, metrics)")
    p.add_argument("--split", default="train", help="dataset split to train on (train; seen/novel only for smoke runs)")
    p.add_argument("--variant", default="s0", choices=["s0", "s1", "tiny"])
    p.add_argument("--size", default="320x180", help="network input WxH")
    p.add_argument("--epochs", type=int, default=10, help="sets the schedule length unless --steps is given")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (schedule length)")
    p.add_argument("--batch", type=int, default=8, help="views per step per process")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--weight-decay", type=float, default=1e-2)
    p.add_argument("--warmup", type=int, default=100, help="warm-up steps")
    p.add_argument("--clip", type=float, default=5.0, help="gradient-norm clip")
    p.add_argument("--workers", type=int, default=1, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from RUN's checkpoint")
    p.add_argument(
        "--init",
        default=None,
        metavar="WEIGHTS",
        help="fine-tune from a .safetensors weights file (its architecture; --variant is ignored). Shipped "
        "weights are reparameterised, so the encoder trains in its fused one-conv-per-block form",
    )
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and checkpoint) after this wall time")
    p.add_argument(
        "--time-schedule",
        action="store_true",
        help="anneal the cosine over --max-minutes of total training time instead of --steps (for a fixed time "
        "budget; not bit-reproducible)",
    )
    p.add_argument("--ckpt-minutes", type=float, default=5.0, help="checkpoint period")
    p.add_argument("--ckpt-steps", type=int, default=None, help="also checkpoint every N steps")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--device", default=None, choices=["cpu", "cuda"], help="default: cuda when available")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast (CUDA)")
    p.add_argument("--no-augment", action="store_true")
    p.add_argument(
        "--theta-random-fraction",
        type=float,
        default=0.0,
        help="share of positive regions trained with a random θ (TargetConfig.theta_random_fraction)",
    )
    p.add_argument(
        "--loss-weight",
        action="append",
        default=[],
        metavar="TERM=W",
        help="override a loss weight (repeatable), e.g. theta_cls=3; terms: " + ", ".join(LossWeights.__annotations__),
    )
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bar")
    args = p.parse_args(argv)
    try:
        w, h = (int(s) for s in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size must be WxH, e.g. 320x180; got {args.size!r}")
    if w % 32 or h % 4 or w < 64 or h < 64:
        p.error(f"--size: width must be a multiple of 32 and height of 4, both >= 64; got {args.size!r}")
    args.width, args.height = w, h
    for name in ("epochs", "batch", "warmup", "log_every"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.steps is not None and args.steps < 1:
        p.error("--steps must be >= 1")
    if args.time_schedule and not args.max_minutes:
        p.error("--time-schedule needs --max-minutes")
    weights = {}
    for item in args.loss_weight:
        name, _, value = item.partition("=")
        if name not in LossWeights.__annotations__:
            p.error(f"--loss-weight: unknown term {name!r}")
        try:
            weights[name] = float(value)
        except ValueError:
            p.error(f"--loss-weight: {item!r} is not TERM=number")
    args.loss_weights = LossWeights(**weights)
    return args


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _batches(loader: DataLoader, device: torch.device) -> Iterator[dict[str, torch.Tensor]]:
    for b in loader:
        yield {k: v.to(device, non_blocking=True) for k, v in b.items()}


# ---------------------------------------------------------------------------------------------- setup
@dataclasses.dataclass
class TrainRun:
    """What ``setup_run`` prepares: this process's place in the job, the network, optimiser, data and state."""

    rank: int
    world: int
    local_rank: int
    device: torch.device
    run: Path
    config: E3GNetConfig
    net: E3GNet
    opt: torch.optim.AdamW
    source: ViewSource
    state: dict[str, Any]


def _load_net(args: argparse.Namespace, run: Path) -> tuple[E3GNet, E3GNetConfig, dict[str, Any] | None, bool]:
    """The network to train: ``--init`` weights (fused when shipped so) or a fresh ``--variant``.

    Returns (net, config, init record or None, whether the encoder is in its fused form).
    """
    if args.init:
        from model.weights import WeightsError, load_weights

        try:
            net, card = load_weights(args.init, input_size=(args.width, args.height))
        except WeightsError as exc:
            raise SystemExit(f"--init: {exc}") from None
        init = {"path": str(args.init), "sha256": card["sha256"], "model_id": card.get("model_id")}
        config, init, reparameterized = net.config, init, bool(card.get("reparameterized"))
    else:
        config = E3GNetConfig().with_variant(args.variant).with_input_size(args.width, args.height)
        net, init, reparameterized = E3GNet(config), None, False
    if args.resume and not reparameterized and saved_reparameterized(run):
        # A fine-tuning run resumed without --init: its checkpoint holds the fused encoder.
        net.reparameterize()
        reparameterized = True
    return net, config, init, reparameterized


def setup_run(args: argparse.Namespace) -> TrainRun:
    """Device and process group, network (``--init``/``--resume``), optimiser, view source and run state."""
    rank, world, local_rank = _dist_info()
    use_cuda = (args.device or ("cuda" if torch.cuda.is_available() else "cpu")) == "cuda"
    if use_cuda and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device available")
    device = torch.device(f"cuda:{local_rank}" if use_cuda else "cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(device)
        torch.backends.cudnn.benchmark = True
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    run = Path(args.out)
    run.mkdir(parents=True, exist_ok=True)

    torch.manual_seed(args.seed)
    net, config, init, reparameterized = _load_net(args, run)
    net = net.to(device).train()
    opt = build_optimizer(net, args.lr, args.weight_decay)
    source = open_source(args.data, config, args.seed, args.split)
    state: dict[str, Any] = {"step": 0, "epoch": 0, "batch_in_epoch": 0, "images_seen": 0, "train_seconds": 0.0}
    if args.resume and (run / STATE).exists():
        state = load_checkpoint(run, net, opt)
        if state["config"] != config.to_dict():
            raise SystemExit(f"--resume: {run} was trained with another config (variant/size); use a new --out")
    total_steps = state.get("total_steps") or args.steps
    if total_steps is None and args.time_schedule:
        total_steps = 10**9  # the clock ends the run
    if total_steps is None:
        total_steps = max(1, args.epochs * (len(source.views()) // (world * args.batch)))
    state.update(
        total_steps=int(total_steps),
        config=config.to_dict(),
        args={k: v for k, v in vars(args).items() if k not in ("resume", "loss_weights")},
        loss_weights=dataclasses.asdict(args.loss_weights),
        world_size=world,
        device=torch.cuda.get_device_name(device) if use_cuda else f"cpu ({os.cpu_count()} cores)",
        reparameterized=reparameterized,
    )
    if init is not None:
        state.setdefault("init", init)
    return TrainRun(rank, world, local_rank, device, run, config, net, opt, source, state)


# ---------------------------------------------------------------------------------------------- loop
def _any_rank(flag: bool, job: TrainRun) -> bool:
    """``flag`` OR-ed over all ranks, so every rank takes the same branch (checkpoint, stop)."""
    if job.world == 1:
        return flag
    t = torch.tensor([float(flag)], device=job.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def _epoch_loader(args: argparse.Namespace, job: TrainRun, augment: AugmentConfig) -> tuple[int, DataLoader]:
    """The rest of the current epoch (after ``batch_in_epoch``) as a DataLoader; returns (views in it, loader)."""
    epoch = job.state["epoch"]
    views, n_batches = epoch_views(job.source, epoch, args.seed, job.rank, job.world, args.batch)
    if n_batches == 0:
        raise SystemExit(f"--data: {len(views)} views per process is fewer than --batch {args.batch}")
    skip = job.state["batch_in_epoch"] * args.batch
    targets = TargetConfig(theta_random_fraction=args.theta_random_fraction)
    dataset = TrainViews(
        job.source, views[skip : n_batches * args.batch], job.config, args.seed, epoch, augment, targets, offset=skip
    )
    loader = DataLoader(
        dataset,
        batch_size=args.batch,
        shuffle=False,
        drop_last=True,
        num_workers=args.workers,
        pin_memory=job.device.type == "cuda",
        persistent_workers=False,
        prefetch_factor=4 if args.workers else None,
    )
    return len(views), loader


def _train_loop(args: argparse.Namespace, job: TrainRun, model: nn.Module, bar: Any, metrics: Any) -> None:
    """Steps until ``total_steps`` or ``--max-minutes``; logs to ``metrics`` and checkpoints on the way."""
    state, net, opt = job.state, job.net, job.opt
    augment = AugmentConfig(enabled=not args.no_augment)
    started = time.monotonic()
    base_seconds = float(state["train_seconds"])
    last_ckpt = started
    sums: dict[str, float] = {}
    n_sum = 0
    while state["step"] < state["total_steps"]:
        num_views, loader = _epoch_loader(args, job, augment)
        for batch in _batches(loader, job.device):
            elapsed = base_seconds + time.monotonic() - started
            progress = elapsed / (args.max_minutes * 60) if args.time_schedule else None
            lr = lr_at(state["step"], state["total_steps"], args.lr, args.warmup, progress)
            for group in opt.param_groups:
                group["lr"] = lr
            with torch.autocast(job.device.type, dtype=torch.bfloat16, enabled=args.amp):
                loss, terms = model(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(net.parameters(), args.clip))
            opt.step()
            state["step"] += 1
            state["batch_in_epoch"] += 1
            state["images_seen"] += args.batch * job.world
            for name, value in {"loss": loss, **terms}.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            n_sum += 1
            elapsed = base_seconds + time.monotonic() - started
            if bar is not None:
                bar.update(1)
                bar.set_postfix({SHORT.get(k, k): f"{v / n_sum:.3f}" for k, v in sums.items()}, refresh=False)
            if state["step"] % args.log_every == 0 or state["step"] == state["total_steps"]:
                if metrics is not None:
                    row = {
                        "step": state["step"],
                        "epoch": state["epoch"],
                        "lr": lr,
                        "images_seen": state["images_seen"],
                        "seconds": round(elapsed, 1),
                        "grad_norm": round(grad_norm, 4),
                        "num_views": num_views * job.world,
                        **{k: round(v / n_sum, 5) for k, v in sums.items()},
                    }
                    metrics.write(json.dumps(row) + "\n")
                    metrics.flush()
                sums, n_sum = {}, 0
            # A time-budgeted schedule counts the whole run's time (resumes included); otherwise this session's.
            session = elapsed if args.time_schedule else time.monotonic() - started
            out_of_time = _any_rank(args.max_minutes is not None and session > args.max_minutes * 60, job)
            done = state["step"] >= state["total_steps"]
            periodic = (time.monotonic() - last_ckpt) > args.ckpt_minutes * 60 or (
                args.ckpt_steps is not None and state["step"] % args.ckpt_steps == 0
            )
            if _any_rank(periodic, job) or done or out_of_time:
                state["train_seconds"] = round(elapsed, 1)
                if job.rank == 0:
                    save_checkpoint(job.run, net, opt, state)
                last_ckpt = time.monotonic()
            if done or out_of_time:
                return
        state["epoch"] += 1
        state["batch_in_epoch"] = 0


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Run (or resume) training; returns the final state dict."""
    job = setup_run(args)
    model: nn.Module = TrainStep(job.net, args.loss_weights).to(job.device)
    if job.world > 1:
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[job.local_rank] if job.device.type == "cuda" else None
        )
    model.train()
    bar = None
    if job.rank == 0 and (args.progress if args.progress is not None else sys.stderr.isatty()):
        from tqdm import tqdm

        total = None if args.time_schedule else job.state["total_steps"]
        bar = tqdm(total=total, initial=job.state["step"], desc="train", dynamic_ncols=True)
    metrics = open(job.run / METRICS, "a") if job.rank == 0 else None  # closed in finally
    try:
        _train_loop(args, job, model, bar, metrics)
    finally:
        if bar is not None:
            bar.close()
        if metrics is not None:
            metrics.close()
        if job.world > 1 and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()
    return job.state


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (``e3grasp train``; also ``python -m training.train`` under torchrun)."""
    args = parse_args(list(sys.argv[1:] if argv is None else argv))
    state = train(args)
    if int(os.environ.get("RANK", "0")) == 0:
        summary = {k: state[k] for k in ("step", "total_steps", "epoch", "images_seen", "train_seconds")}
        print(json.dumps({"run": str(args.out), **summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
