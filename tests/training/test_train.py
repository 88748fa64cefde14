"""Trainer: the loss falls, runs are deterministic, resume continues exactly, DDP runs on 2 gloo processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from training.checkpoint import CHECKPOINT, METRICS, STATE
from training.train import main

REPO = Path(__file__).resolve().parents[2]
TINY = ["--variant", "tiny", "--size", "96x64", "--workers", "0", "--threads", "1", "--no-progress"]


def rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / METRICS).read_text().splitlines()]


def state(run: Path) -> dict:
    return json.loads((run / STATE).read_text())


@pytest.mark.timeout(120)
def test_twenty_steps_lower_the_loss(tmp_path):
    run = tmp_path / "run"
    args = ["--data", "toy:8", "--out", str(run), "--batch", "4", "--steps", "20", "--log-every", "1"]
    assert main([*args, *TINY, "--lr", "3e-3", "--warmup", "3", "--no-augment"]) == 0
    losses = [r["loss"] for r in rows(run)]
    assert len(losses) == 20 and all(np.isfinite(losses))
    assert np.mean(losses[-4:]) < 0.8 * np.mean(losses[:4])
    heat = [r["heatmap"] for r in rows(run)]
    assert np.mean(heat[-4:]) < np.mean(heat[:4])
    assert state(run)["step"] == 20 and state(run)["images_seen"] == 80


@pytest.mark.timeout(120)
def test_resume_after_a_stop_continues_the_step_count_and_matches_an_uninterrupted_run(tmp_path):
    common = ["--data", "toy:12", "--batch", "4", "--steps", "6", "--log-every", "1", "--seed", "3", *TINY]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main([*common, "--out", str(straight)]) == 0
    # --max-minutes ~0 stops (and checkpoints) after the first step, as a kill after a checkpoint would.
    assert main([*common, "--out", str(split), "--max-minutes", "0.00001"]) == 0
    assert state(split)["step"] == 1
    assert main([*common, "--out", str(split), "--resume"]) == 0
    assert state(split)["step"] == 6 and state(split)["images_seen"] == 24
    assert [r["step"] for r in rows(split)] == [1, 2, 3, 4, 5, 6]
    a, b = load_file(str(straight / CHECKPOINT)), load_file(str(split / CHECKPOINT))
    assert a.keys() == b.keys() and any(k.startswith("optim.") for k in a)
    worst = max(float(np.abs(a[k].astype(np.float64) - b[k]).max()) for k in a if a[k].size)
    assert worst < 1e-4


def test_bad_arguments_name_the_flag(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--data", "toy:4", "--out", str(tmp_path), "--size", "100x"])
    assert "--size" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--data", "toy:4", "--out", str(tmp_path), "--loss-weight", "nonsense=2"])
    assert "--loss-weight" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--data"):
        main(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r"), *TINY])


@pytest.mark.timeout(180)
def test_ddp_two_gloo_processes(tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    cmd += ["-m", "training.train", "--data", "toy:8", "--out", str(run), "--batch", "2", "--steps", "3"]
    cmd += ["--log-every", "1", "--device", "cpu", *TINY]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=170)
    assert done.returncode == 0, done.stderr[-3000:]
    st = state(run)
    assert st["world_size"] == 2 and st["step"] == 3 and st["images_seen"] == 12
    assert [r["num_views"] for r in rows(run)] == [8, 8, 8]
