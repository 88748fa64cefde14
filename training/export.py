"""``e3grasp export``: a training run → reparameterised, validated safetensors + model card.

Loads ``RUN/checkpoint.safetensors`` (model tensors only), fuses every MobileOne block
(``E3GNet.reparameterize``), checks that the fused network reproduces the train-form network in eval
mode and that the stored (optionally float16) file reproduces the fused one, then writes it with
``model.weights.save_weights``. The card records the training facts from ``RUN/state.json`` and
``RUN/metrics.jsonl``: data, steps, images seen, wall time, hardware and a loss-curve summary.

Example:
    e3grasp export --run runs/s0 --out model/weights/
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

import torch

from model.config import E3GNetConfig
from model.e3gnet import E3GNet
from model.preprocess import build_input
from model.weights import load_weights, save_weights
from training.checkpoint import CHECKPOINT, METRICS, STATE, load_checkpoint

LOSS_KEYS = ("loss", "heatmap", "theta_cls", "theta_offset", "width", "depth", "rotation", "refine_offset")


def loss_curve(run: Path, points: int = 10) -> list[dict[str, Any]]:
    """About ``points`` evenly spaced rows of the metrics log (always the first and the last)."""
    path = run / METRICS
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        return []
    picks = sorted({round(i * (len(rows) - 1) / max(1, points - 1)) for i in range(points)})
    keep = ("step", "images_seen", "seconds", *LOSS_KEYS)
    return [{k: rows[i][k] for k in keep if k in rows[i]} for i in picks]


def _probe_input(config: E3GNetConfig, seed: int = 0) -> torch.Tensor:
    """A fixed, plausible input (a tilted plane with a bump) for the equivalence checks."""
    g = torch.Generator().manual_seed(seed)
    h, w = config.input.height, config.input.width
    v, u = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    depth = (0.6 + 0.1 * v - 0.08 * torch.exp(-((u - 0.5) ** 2 + (v - 0.5) ** 2) / 0.02))[None, None]
    rgb = torch.rand(1, 3, h, w, generator=g)
    f = 0.72 * w
    k = torch.tensor([[f, f, (w - 1) / 2, (h - 1) / 2]])
    return build_input(rgb, depth, k, config.input)


@torch.no_grad()
def _max_dense_diff(a: E3GNet, b: E3GNet, x: torch.Tensor) -> float:
    out_a, out_b = a.forward_dense(x), b.forward_dense(x)
    return max(float((out_a[k] - out_b[k]).abs().max()) for k in out_a)


def export_run(run: Path, out_dir: Path, name: str | None = None, half: bool = True, note: str = "") -> dict[str, Any]:
    """Export a run; returns the model card written. Raises ``ValueError`` on a bad run or a failed check."""
    if not (run / STATE).is_file() or not (run / CHECKPOINT).is_file():
        raise ValueError(f"--run: {run} has no {STATE} / {CHECKPOINT} (not a training run directory)")
    state = json.loads((run / STATE).read_text())
    config = E3GNetConfig.from_dict(state["config"])
    net = E3GNet(config)
    if state.get("reparameterized"):  # a fine-tuning run of fused (shipped) weights
        net.reparameterize()
    load_checkpoint(run, net)
    net.eval()
    fused = copy.deepcopy(net).reparameterize()
    x = _probe_input(config)
    reparam_diff = _max_dense_diff(net, fused, x)
    if reparam_diff > 1e-3:
        raise ValueError(f"reparameterisation changed the outputs by {reparam_diff:.3g} (> 1e-3)")
    name = name or f"e3gnet-{config.encoder.variant}"
    path = out_dir / f"{name}.safetensors"
    args = state.get("args", {})
    card = {
        "name": name,
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "training": {
            "data": args.get("data"),
            "split": args.get("split", "train"),
            "steps": state["step"],
            "schedule_steps": state.get("total_steps"),
            "epochs_completed": state.get("epoch"),
            "images_seen": state["images_seen"],
            "train_seconds": state["train_seconds"],
            "hardware": state.get("device"),
            "world_size": state.get("world_size", 1),
            "input_size": [config.input.width, config.input.height],
            "batch_per_process": args.get("batch"),
            "optimizer": f"AdamW lr {args.get('lr')} wd {args.get('weight_decay')}, warm-up {args.get('warmup')}"
            " steps + cosine to 2 %",
            "augmentation": "none"
            if args.get("no_augment")
            else "colour jitter and colour dropout (grey / flat / channel shuffle), depth noise/holes/edge dropout, "
            "region scale U[0.8, 1.2]",
            "init": state.get("init"),
            "seed": args.get("seed"),
            "loss_curve": loss_curve(run),
            "note": note,
        },
        "checks": {"reparam_max_abs_diff": reparam_diff},
    }
    rows = (run / METRICS).read_text().splitlines() if (run / METRICS).is_file() else []
    if rows:
        card["training"]["num_views_last_epoch"] = json.loads(rows[-1]).get("num_views")
    save_weights(fused, path, card=card, half=half)
    loaded, _ = load_weights(path)
    stored_diff = _max_dense_diff(fused, loaded, x)
    card["checks"]["stored_max_abs_diff"] = stored_diff
    if stored_diff > 5e-2:
        raise ValueError(f"stored weights differ from the fused model by {stored_diff:.3g}; export without --half")
    return save_weights(fused, path, card=card, half=half)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: ``e3grasp export --run RUN --out DIR [--name N] [--fp32]``.

    ``e3grasp export --format onnx --out DIR [--weights W]`` hands over to ``model.onnx_export``.
    """
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--format", choices=("safetensors", "onnx"), default="safetensors")
    fmt, rest = pre.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    if fmt.format == "onnx":
        from model.onnx_export import main as export_onnx_main

        return export_onnx_main(rest)
    p = argparse.ArgumentParser(prog="e3grasp export", description="Export a training run to shipped weights.")
    p.add_argument("--run", required=True, type=Path, help="training run directory")
    p.add_argument("--out", required=True, type=Path, help="output directory (e.g. model/weights/)")
    p.add_argument("--name", default=None, help="file stem (default e3gnet-<variant>)")
    p.add_argument("--fp32", action="store_true", help="store float32 (default float16 storage)")
    p.add_argument("--note", default="", help="free text for the card (data recipe, caveats)")
    p.add_argument("--format", choices=("safetensors", "onnx"), default="safetensors", help="onnx: model/onnx_export")
    args = p.parse_args(rest)
    try:
        card = export_run(args.run, args.out, args.name, half=not args.fp32, note=args.note)
    except ValueError as exc:
        print(f"e3grasp export: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"weights": str(args.out / f"{card['name']}.safetensors"), **card["checks"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
