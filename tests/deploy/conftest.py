"""Fixtures for the reliability suite: real ``e3grasp serve`` processes (tiny random-init net, 160x96).

The server launcher and load generator live in ``scripts/soak.py`` (the long soak run uses the same
code), loaded here by path because ``scripts/`` is not a package.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.script_module import load_script

REPO = Path(__file__).resolve().parents[2]


soak = load_script(REPO / "scripts" / "soak.py", "e3grasp_soak")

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
