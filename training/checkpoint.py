"""Run-directory checkpoints of ``e3grasp train``: model + AdamW tensors and the run state, never pickled.

``RUN/checkpoint.safetensors`` holds the model and AdamW tensors, ``RUN/state.json`` the step counters,
schedule and arguments; both are written to a temp file and renamed, so a crash leaves the previous pair.
``RUN/metrics.jsonl`` (one JSON object per logged step) is appended by the trainer.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

CHECKPOINT = "checkpoint.safetensors"
STATE = "state.json"
METRICS = "metrics.jsonl"


def save_checkpoint(run: Path, net: nn.Module, opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Model + AdamW tensors to safetensors, counters to JSON; each written to a temp file then renamed."""
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    for pid, pstate in opt.state_dict()["state"].items():
        for key, value in pstate.items():
            tensors[f"optim.{pid}.{key}"] = torch.as_tensor(value).detach().cpu().contiguous()
    tmp = run / (CHECKPOINT + ".tmp")
    save_file(tensors, str(tmp))
    os.replace(tmp, run / CHECKPOINT)
    tmp_state = run / (STATE + ".tmp")
    tmp_state.write_text(json.dumps(state, indent=2) + "\n")
    os.replace(tmp_state, run / STATE)


def load_checkpoint(run: Path, net: nn.Module, opt: torch.optim.Optimizer | None = None) -> dict[str, Any]:
    """Restore model (and optimizer) tensors from ``run``; returns the saved state dict."""
    state = json.loads((run / STATE).read_text())
    tensors = load_file(str(run / CHECKPOINT))
    net.load_state_dict({k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")})
    if opt is not None:
        saved = opt.state_dict()
        per_param: dict[int, dict[str, torch.Tensor]] = {}
        for name, value in tensors.items():
            if name.startswith("optim."):
                _, pid, key = name.split(".", 2)
                per_param.setdefault(int(pid), {})[key] = value
        saved["state"] = per_param
        opt.load_state_dict(saved)
    return state


def saved_reparameterized(run: Path) -> bool:
    """Whether ``run`` holds a checkpoint of the fused (reparameterised) encoder, e.g. a fine-tuning run."""
    return (run / STATE).exists() and bool(json.loads((run / STATE).read_text()).get("reparameterized"))
