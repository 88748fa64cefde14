"""``e3grasp serve`` refuses to start, with a clear message and a non-zero exit, on bad weights or settings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import REPO, free_port


def serve(*flags: str, timeout: float = 180) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--host", "127.0.0.1"]
    cmd += ["--http-port", str(free_port()), "--grpc-port", str(free_port()), *flags]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_missing_weights_exit_non_zero_naming_the_file(tmp_path: Path):
    missing = tmp_path / "nope.safetensors"
    done = serve("--weights", str(missing))
    assert done.returncode == 3
    assert "cannot load weights" in done.stderr and str(missing) in done.stderr


def test_corrupt_weights_exit_non_zero(tmp_path: Path):
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all" + bytes(64))
    done = serve("--weights", str(corrupt))
    assert done.returncode == 3
    assert "cannot load weights" in done.stderr and "corrupt.safetensors" in done.stderr
    assert "Traceback" not in done.stderr


def test_bad_settings_exit_2_naming_the_field():
    done = serve("--max-batch-size", "0", timeout=60)
    assert done.returncode == 2
    assert "max_batch_size" in done.stderr
    both = serve("--random-init", "--weights", "x.safetensors", timeout=60)
    assert both.returncode == 2 and "--random-init" in both.stderr
