"""Weights I/O: safetensors tensors + a JSON model card, validated on load (never unpickles).

A weights file ``NAME.safetensors`` carries its model card twice: in the safetensors metadata (so one
file is self-describing) and beside it as ``model_card.json`` (so humans and CI can read it). The card
holds the architecture config, which is checked against the code: unknown keys, missing tensors,
unexpected tensors and shape mismatches fail with a message naming the tensor or key.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from model.config import E3GNetConfig
from model.e3gnet import E3GNet

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "e3gnet-s0.safetensors"
CARD_KEY = "e3grasp_model_card"
FORMAT_VERSION = 1


class WeightsError(RuntimeError):
    """Missing, corrupt or mismatched weights; the message says which file and what is wrong."""


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


FLOAT16_SAFE = 60000.0  # float16 overflows to Inf above 65504


def save_weights(
    model: E3GNet, path: str | Path, card: dict[str, Any] | None = None, half: bool = False
) -> dict[str, Any]:
    """Write a (reparameterised) model to ``path`` and its card to ``model_card.json`` beside it.

    Args:
        model: the network; reparameterised models are stored as such (``card["reparameterized"]``).
        path: destination ``.safetensors`` file.
        card: extra model-card fields (training data, metrics, date ...).
        half: store floating tensors as float16 (loading casts back to float32); a tensor with values
            beyond float16's range (e.g. BatchNorm running variances behind a fine-tuned fused encoder)
            stays float32 rather than turning into Inf.

    Returns:
        The full model card written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for name, tensor in model.state_dict().items():
        t = tensor.detach().cpu().contiguous()
        if half and t.is_floating_point() and (t.numel() == 0 or float(t.abs().max()) < FLOAT16_SAFE):
            t = t.half()
        tensors[name] = t
    full_card = {
        "format_version": FORMAT_VERSION,
        "architecture": "E3GNet",
        "config": model.config.to_dict(),
        "reparameterized": model.is_reparameterized,
        "storage_dtype": "float16" if half else "float32",
        "num_parameters": int(sum(t.numel() for t in tensors.values() if t.is_floating_point())),
        **(card or {}),
    }
    save_file(tensors, str(path), metadata={CARD_KEY: json.dumps(full_card)})
    (path.parent / "model_card.json").write_text(json.dumps(full_card, indent=2) + "\n")
    return full_card


def read_card(path: str | Path) -> dict[str, Any]:
    """Read the model card embedded in a weights file."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file not found: {path}")
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        raise WeightsError(f"{path}: not a readable safetensors file ({exc})") from None
    if CARD_KEY not in metadata:
        raise WeightsError(f"{path}: no e3grasp model card in the safetensors metadata")
    try:
        card = json.loads(metadata[CARD_KEY])
    except json.JSONDecodeError as exc:
        raise WeightsError(f"{path}: model card is not valid JSON ({exc})") from None
    if card.get("architecture") != "E3GNet":
        raise WeightsError(f"{path}: architecture {card.get('architecture')!r} is not E3GNet")
    if card.get("format_version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: format_version {card.get('format_version')} unsupported (want {FORMAT_VERSION})")
    return card


def load_weights(
    path: str | Path, device: str | torch.device = "cpu", input_size: tuple[int, int] | None = None
) -> tuple[E3GNet, dict[str, Any]]:
    """Build the network described by a weights file and load its tensors, validating everything.

    Args:
        path: ``.safetensors`` file written by :func:`save_weights`.
        device: where to put the model.
        input_size: optional (width, height) overriding the card's network input size.

    Returns:
        (model in eval mode, model card with ``sha256`` and ``path`` added).

    Raises:
        WeightsError: file missing, unreadable, card invalid, or tensors not matching the architecture.
    """
    path = Path(path)
    card = read_card(path)
    try:
        config = E3GNetConfig.from_dict(card["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise WeightsError(f"{path}: model card config does not match this code: {exc}") from None
    if input_size is not None:
        config = config.with_input_size(*input_size)
    model = E3GNet(config)
    if card.get("reparameterized"):
        model.reparameterize()
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise WeightsError(f"{path}: corrupt tensor data ({exc})") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise WeightsError(
            f"{path}: tensors do not match the architecture: missing {missing[:5]}{'...' if len(missing) > 5 else ''}"
            f", unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}"
        )
    for name, tensor in tensors.items():
        if tuple(tensor.shape) != tuple(expected[name].shape):
            raise WeightsError(
                f"{path}: tensor {name!r} has shape {tuple(tensor.shape)}, expected {tuple(expected[name].shape)}"
            )
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise WeightsError(f"{path}: tensor {name!r} contains NaN or Inf")
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in tensors.items()})
    model.eval().to(device)
    card = {**card, "sha256": file_sha256(path), "path": str(path)}
    return model, card
