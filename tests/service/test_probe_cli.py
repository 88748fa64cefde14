"""``e3grasp-client probe`` against the real server: health, latency percentiles as JSON, exit code."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import REPO, Served, free_port


def probe(*args: str) -> tuple[int, dict]:
    done = subprocess.run(
        [sys.executable, "-m", "e3grasp_client.cli", "probe", *args],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return done.returncode, json.loads(done.stdout)


def test_probe_rest_and_grpc(server: Served):
    for target, transport in ((server.url, "rest"), (server.target, "grpc")):
        code, report = probe(target, "--n", "3")
        assert code == 0, report
        assert report["transport"] == transport
        assert report["live"] and report["ready"] and report["model_id"] == "random-init-s0-seed0"
        assert report["ok"] == 3 and report["errors"] == {}
        lat = report["latency_ms"]
        assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]


def test_probe_fails_on_a_dead_server():
    code, report = probe(f"http://127.0.0.1:{free_port()}", "--n", "1", "--timeout-s", "2")
    assert code == 1
    assert report["live"] is False


def test_probe_fails_when_p99_is_over_budget(server: Served):
    code, report = probe(server.url, "--n", "2", "--max-p99-ms", "0.001")
    assert code == 1 and report["ok"] == 2 and "p99" in report["failure"]
