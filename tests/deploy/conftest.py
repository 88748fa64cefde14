"""Fixtures for the reliability suite: real ``e3grasp serve`` processes (tiny random-init net, 160x96).

The server launcher and load generator live in ``scripts/soak.py`` (the long soak run uses the same
code), loaded here by path because ``scripts/`` is not a package.
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]


def _load_soak() -> ModuleType:
    spec = importlib.util.spec_from_file_location("e3grasp_soak", REPO / "scripts" / "soak.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module through sys.modules
    spec.loader.exec_module(module)
    return module


soak = _load_soak()

# One-frame batches that each take >= HOLD_MS (--debug-batch-delay-ms): a request sent while another is
# computing is certainly still queued when its client goes away.
HOLD_MS = 700


@pytest.fixture(scope="session")
def servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    """Two servers started in parallel: ``load`` (batching, queue 64) and ``hold`` (slow 1-frame batches)."""
    logs = tmp_path_factory.mktemp("deploy-serve")
    started = {
        "load": soak.launch_server(
            logs / "load.log", "--max-batch-size", "8", "--max-delay-ms", "5", "--max-queue-size", "64",
            "--shared-memory",
        ),
        "hold": soak.launch_server(
            logs / "hold.log", "--max-batch-size", "1", "--max-delay-ms", "0", "--max-queue-size", "4",
            "--debug-batch-delay-ms", str(HOLD_MS),
        ),
    }  # fmt: skip
    try:
        yield started
    finally:
        for server in started.values():
            server.terminate()


@pytest.fixture(scope="session")
def load_server(servers: dict) -> object:
    return servers["load"].wait_ready()


@pytest.fixture(scope="session")
def hold_server(servers: dict) -> object:
    return servers["hold"].wait_ready()


@pytest.fixture(scope="session")
def onnx_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny seed-0 160x96 network exported once through ``e3grasp export --format onnx``.

    The same network ``launch_server`` serves, so servers can start with ``--onnx-dir`` on it.
    """
    import torch

    from e3grasp.cli import main as e3grasp_main

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("onnx")
    argv = ["export", "--format", "onnx", "--out", str(out), "--random-init", "--variant", "tiny", "--input-size"]
    with warnings.catch_warnings():  # torch.export internals warn about their own pytree API
        warnings.filterwarnings("ignore", message=".*LeafSpec.*", category=FutureWarning)
        assert e3grasp_main([*argv, "160x96"]) == 0
    return out
