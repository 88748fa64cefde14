"""Fixtures for the service tests: real ``e3grasp serve`` processes on free loopback ports.

Two servers start in parallel once per session (torch import + warm-up dominate on 2 cores):
``server`` (batching on, 8 MB request cap) and ``slow_server`` (one-frame batches that each take
2 s via ``--debug-batch-delay-ms``, a 2-frame queue, for health-under-load, queue-full, deadline and
SIGTERM drills). Both run a seeded random-init network at 160x96.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 240  # torch import + warm-up while other engineers' jobs share the 2 cores
MAX_REQUEST_BYTES = 8 * 1024 * 1024
SLOW_BATCH_MS = 2000  # long enough that probes and queue filling fit inside one batch on a loaded box


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Served:
    """One running server process."""

    proc: subprocess.Popen
    http_port: int
    grpc_port: int
    log: IO[str]
    extra: dict = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.grpc_port}"

    def log_text(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()[-4000:]

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> Served:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"e3grasp serve exited with {self.proc.returncode}:\n{self.log_text()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.25)
        pytest.fail(f"e3grasp serve not ready after {timeout_s} s:\n{self.log_text()}")

    def metrics(self) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
        """Every sample of /metrics keyed by (name, sorted labels)."""
        text = httpx.get(f"{self.url}/metrics", timeout=5.0).text
        out = {}
        for family in text_string_to_metric_families(text):
            for sample in family.samples:
                out[(sample.name, tuple(sorted(sample.labels.items())))] = sample.value
        return out

    def metric(self, name: str, **labels: str) -> float:
        """Sum of the samples of ``name`` whose labels include ``labels``."""
        return sum(v for (n, lab), v in self.metrics().items() if n == name and set(labels.items()) <= set(lab))

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode


def launch(log_path: Path, *flags: str) -> Served:
    """Start ``e3grasp serve --random-init`` at 160x96 on free ports (returns without waiting)."""
    http_port, grpc_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--random-init", "--input-size", "160x96"]
    cmd += ["--host", "127.0.0.1", "--http-port", str(http_port), "--grpc-port", str(grpc_port)]
    cmd += ["--num-threads", "1", *flags]
    log = log_path.open("w")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    return Served(proc, http_port, grpc_port, log)


@pytest.fixture(scope="session")
def _servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Served]]:
    logs = tmp_path_factory.mktemp("serve")
    servers = {
        "main": launch(
            logs / "main.log", "--max-batch-size", "4", "--max-delay-ms", "150", "--max-queue", "64",
            "--max-request-bytes", str(MAX_REQUEST_BYTES), "--shared-memory",
        ),
        "slow": launch(
            logs / "slow.log", "--max-batch-size", "1", "--max-delay-ms", "0", "--max-queue", "2",
            "--debug-batch-delay-ms", str(SLOW_BATCH_MS), "--shutdown-delay-s", "1", "--drain-timeout-s", "20",
        ),
    }  # fmt: skip
    try:
        yield servers
    finally:
        for s in servers.values():
            s.stop()


@pytest.fixture(scope="session")
def server(_servers: dict[str, Served]) -> Served:
    """Batching server: max batch 4, 150 ms delay, 8 MB request cap, shared memory on."""
    return _servers["main"].wait_ready()


@pytest.fixture(scope="session")
def slow_server(_servers: dict[str, Served]) -> Served:
    """Each batch is one frame and takes >= 2 s; queue holds 2 frames."""
    return _servers["slow"].wait_ready()


@pytest.fixture(scope="session")
def plain_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """A server with default settings (no ``--shared-memory``), started on first use.

    The slow server is stopped by the SIGTERM drills, so tests of defaults that run later need their own.
    """
    served = launch(tmp_path_factory.mktemp("serve-plain") / "plain.log", "--max-batch-size", "1")
    try:
        yield served.wait_ready()
    finally:
        served.stop()


def make_scene(height: int = 240, width: int = 320, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """A synthetic tabletop: a table at 0.7 m with two boxes; (rgb, uint16 mm depth, intrinsics)."""
    rng = np.random.default_rng(seed)
    depth = np.full((height, width), 700, np.uint16)
    rgb = np.full((height, width, 3), 90, np.uint8)
    boxes = ((0.3, 0.3, 0.3, 0.2, 620, (200, 40, 40)), (0.5, 0.6, 0.2, 0.25, 650, (40, 160, 60)))
    for v0, u0, dv, du, z, colour in boxes:
        rows = slice(int(v0 * height), int((v0 + dv) * height))
        cols = slice(int(u0 * width), int((u0 + du) * width))
        depth[rows, cols] = z
        rgb[rows, cols] = colour
    rgb = np.clip(rgb.astype(np.int16) + rng.integers(-10, 10, rgb.shape), 0, 255).astype(np.uint8)
    f = 0.9 * width
    return rgb, depth, {"fx": f, "fy": f, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5}


@pytest.fixture(scope="session")
def scene() -> tuple[np.ndarray, np.ndarray, dict]:
    return make_scene()
