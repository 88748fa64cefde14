"""``e3grasp soup``: a weighted average of weights files in weight space (a "model soup").

Checkpoints along one fine-tuning run sit in one basin, so their weighted mean is a model too, often
better than either end (Wortsman et al., "Model soups", ICML 2022). The shipped weights are such a mean
of two checkpoints of one run (see model/weights/MODEL_CARD.md). All ingredients must share the
architecture and form (fused or not); BatchNorm statistics are averaged like every other tensor.

Example::

    e3grasp soup runs/final/new/e3gnet-s0.safetensors:0.7 runs/mid/e3gnet-s0.safetensors:0.3 \\
        --out model/weights
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

from model.weights import WeightsError, load_weights, save_weights


def parse_ingredient(text: str) -> tuple[Path, float]:
    """``PATH:WEIGHT`` (or ``PATH``, weight 1) → (path, weight)."""
    path, sep, weight = text.rpartition(":")
    if not sep:
        return Path(text), 1.0
    try:
        value = float(weight)
    except ValueError:
        raise argparse.ArgumentTypeError(f"ingredient {text!r}: weight {weight!r} is not a number") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"ingredient {text!r}: weight must be > 0")
    return Path(path), value


def make_soup(ingredients: list[tuple[Path, float]], out_dir: Path, name: str | None = None) -> dict[str, Any]:
    """Average ``ingredients`` (normalised weights) and write ``<out_dir>/<name>.safetensors`` + card.

    The card is the first ingredient's, with a ``soup`` record listing every ingredient's file, sha256,
    model id, training steps and weight.

    Raises:
        ValueError: fewer than two ingredients, or ingredients of different architectures.
        WeightsError: an ingredient does not load.
    """
    if len(ingredients) < 2:
        raise ValueError("a soup needs at least two ingredients")
    total = sum(w for _, w in ingredients)
    models, cards = [], []
    for path, _ in ingredients:
        model, card = load_weights(path)
        models.append(model)
        cards.append(card)
    first = cards[0]
    for card, (path, _) in zip(cards[1:], ingredients[1:], strict=True):
        if card["config"] != first["config"] or card.get("reparameterized") != first.get("reparameterized"):
            raise ValueError(f"{path}: architecture differs from {ingredients[0][0]}")
    states = [m.state_dict() for m in models]
    averaged = {}
    for key, tensor in states[0].items():
        if tensor.is_floating_point():
            averaged[key] = sum(s[key].double() * (w / total) for s, (_, w) in zip(states, ingredients, strict=True))
            averaged[key] = averaged[key].to(tensor.dtype)
        else:
            averaged[key] = tensor
    soup = models[0]
    with torch.no_grad():
        soup.load_state_dict(averaged)
    record = [
        {
            "file": str(path),
            "sha256": card["sha256"],
            "model_id": card.get("model_id"),
            "steps": card.get("training", {}).get("steps"),
            "images_seen": card.get("training", {}).get("images_seen"),
            "weight": w / total,
        }
        for (path, w), card in zip(ingredients, cards, strict=True)
    ]
    extra = {k: v for k, v in first.items() if k not in ("sha256", "path", "format_version", "architecture")}
    extra.pop("config", None)
    extra.pop("reparameterized", None)
    extra.pop("storage_dtype", None)
    extra.pop("num_parameters", None)
    extra["soup"] = record
    half = first.get("storage_dtype") == "float16"
    name = name or first.get("name") or ingredients[0][0].stem
    return save_weights(soup, out_dir / f"{name}.safetensors", card=extra, half=half)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: ``e3grasp soup A.safetensors:0.7 B.safetensors:0.3 --out DIR [--name N]``."""
    p = argparse.ArgumentParser(prog="e3grasp soup", description=__doc__.split("\n\n")[0])
    p.add_argument("ingredients", nargs="+", type=parse_ingredient, metavar="WEIGHTS[:W]")
    p.add_argument("--out", required=True, type=Path, help="output directory (e.g. model/weights)")
    p.add_argument("--name", default=None, help="file stem (default: the first ingredient's name)")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        card = make_soup(args.ingredients, args.out, args.name)
    except (ValueError, WeightsError) as exc:
        print(f"e3grasp soup: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"weights": str(args.out / f"{card['name']}.safetensors"), "soup": card["soup"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
