"""ctest fixture for the C++ client tests: real ``e3grasp serve`` processes on free loopback ports.

``start --state DIR`` launches two servers in parallel and returns once both are ready:

* ``plain``: the bundled weights, batching off (max batch 1), no TLS: parity with the Python client;
* ``secure``: TLS (a throwaway self-signed certificate made with ``openssl``) and an API key, a seeded
  random-init network at 160x96 whose every batch takes ``SLOW_BATCH_MS`` (``--debug-batch-delay-ms``),
  for the TLS / API-key, deadline and latest-frame-wins tests.

It then runs the Python client on ``samples/scene_0000`` against ``plain`` (unary and stream) and writes
the grasps, with every number at full precision, to ``DIR/reference.txt``; the C++ tests compare
against it. ``DIR/servers.env`` holds ``key=value`` lines for the tests. ``stop --state DIR`` sends
SIGTERM (then SIGKILL after a bounded wait). Every wait here is bounded.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[3]
API_KEY = "cpp-client-test-key"
SLOW_BATCH_MS = 1000
START_TIMEOUT_S = 180
SAMPLE = REPO / "samples" / "scene_0000"


def say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_certificate(state: Path) -> tuple[Path, Path]:
    cert, key = state / "cert.pem", state / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
         "-days", "1", "-subj", "/CN=localhost", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    return cert, key


def launch(state: Path, name: str, flags: list[str], env: dict[str, str]) -> dict[str, object]:
    http_port, grpc_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--host", "127.0.0.1", "--http-port", str(http_port)]
    cmd += ["--grpc-port", str(grpc_port), "--num-threads", "1", "--max-batch-size", "1", "--log-level", "warning"]
    log = (state / f"{name}.log").open("w")
    proc = subprocess.Popen(
        cmd + flags, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    return {"proc": proc, "grpc_port": grpc_port, "log": state / f"{name}.log"}


class ServerExited(Exception):
    def __init__(self, name: str, log: str) -> None:
        super().__init__(f"e3grasp serve ({name}) exited early:\n{log}")
        self.name = name


def wait_ready(servers: dict[str, dict[str, object]], clients: dict[str, object]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    waiting = set(servers)
    while waiting and time.monotonic() < deadline:
        for name in sorted(waiting):
            proc = servers[name]["proc"]
            if proc.poll() is not None:
                raise ServerExited(name, Path(servers[name]["log"]).read_text()[-3000:])
            if clients[name].is_ready(timeout_s=2.0):
                waiting.discard(name)
        time.sleep(0.25)
    if waiting:
        raise SystemExit(f"e3grasp serve not ready after {START_TIMEOUT_S} s: {sorted(waiting)}")


def load_sample() -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    bgr = cv2.imread(str(SAMPLE / "rgb.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(SAMPLE / "depth.png"), cv2.IMREAD_UNCHANGED)
    k = json.loads((SAMPLE / "intrinsics.json").read_text())
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, {key: k[key] for key in ("fx", "fy", "cx", "cy")}


def grasp_rows(grasps: object) -> list[str]:
    """One line per grasp: score width height depth t(3) q(4) R(9) pose(16) object_id, full precision."""
    rows = []
    quats = grasps.as_quaternions()
    poses = grasps.as_matrices()
    for i in range(len(grasps)):
        numbers = [grasps.scores[i], grasps.widths[i], grasps.heights[i], grasps.depths[i]]
        numbers += [*grasps.translations[i], *quats[i], *grasps.rotations[i].reshape(-1), *poses[i].reshape(-1)]
        rows.append(" ".join(repr(float(v)) for v in numbers) + f" {int(grasps.object_ids[i])}")
    return rows


def write_reference(client: object, path: Path) -> None:
    rgb, depth, k = load_sample()
    unary = client.detect(rgb, depth, k, depth_scale=0.001)
    (streamed,) = list(client.stream([{"rgb": rgb, "depth": depth, "intrinsics": k}]))
    if streamed.error is not None:
        raise SystemExit(f"Python stream reference failed: {streamed.error}")
    lines = []
    for mode, result in (("unary", unary), ("stream", streamed)):
        rows = grasp_rows(result.grasps)
        lines += [f"{mode} {len(rows)}", *rows]
    path.write_text("\n".join(lines) + "\n")
    say(f"reference: {len(unary.grasps)} grasps (unary), {len(streamed.grasps)} (stream) from {SAMPLE}")


def start_servers(
    state: Path, servers: dict[str, dict[str, object]], specs: dict[str, tuple[list[str], dict[str, str]]], cert: Path
) -> dict[str, object]:
    """Waits for every server; one that exits early (a port taken in between?) is started once more."""
    from e3grasp_client import GraspGrpcClient

    started = time.monotonic()
    for attempt in (1, 2):
        (state / "pids").write_text("\n".join(str(s["proc"].pid) for s in servers.values()) + "\n")
        clients = {
            "plain": GraspGrpcClient(f"127.0.0.1:{servers['plain']['grpc_port']}", timeout_s=60),
            "secure": GraspGrpcClient(f"localhost:{servers['secure']['grpc_port']}", api_key=API_KEY,
                                      root_certificates=cert.read_bytes()),
        }  # fmt: skip
        try:
            wait_ready(servers, clients)
            break
        except ServerExited as exited:
            for client in clients.values():
                client.close()
            if attempt == 2:
                stop(state, quiet=True)
                raise SystemExit(str(exited)) from None
            # Free ports are picked before the server binds them, so another process can take one.
            say(f"{exited}\nstarting {exited.name} once more on other ports")
            servers[exited.name] = launch(state, exited.name, *specs[exited.name])
    say(f"servers ready in {time.monotonic() - started:.1f} s")
    return clients


def start(state: Path) -> None:
    state.mkdir(parents=True, exist_ok=True)
    stop(state, quiet=True)  # a fixture left over from an interrupted run
    cert, key = make_certificate(state)
    plain_env = {k: v for k, v in os.environ.items() if k != "E3GRASP_API_KEY"}
    secure_env = {**plain_env, "E3GRASP_API_KEY": API_KEY}  # the key stays out of `ps`
    specs = {
        "plain": ([], plain_env),
        "secure": ([
            "--random-init", "--input-size", "160x96", "--tls-cert-file", str(cert), "--tls-key-file", str(key),
            "--debug-batch-delay-ms", str(SLOW_BATCH_MS), "--max-queue-size", "4",
        ], secure_env),
    }  # fmt: skip
    servers = {name: launch(state, name, *spec) for name, spec in specs.items()}
    try:
        clients = start_servers(state, servers, specs, cert)
        write_reference(clients["plain"], state / "reference.txt")
    except BaseException:
        stop(state, quiet=True)  # ctest may not run the cleanup fixture after a failed set-up
        raise
    env_lines = {
        "plain_target": f"127.0.0.1:{servers['plain']['grpc_port']}",
        "secure_target": f"localhost:{servers['secure']['grpc_port']}",
        "api_key": API_KEY,
        "ca_file": str(cert),
        "slow_batch_ms": str(SLOW_BATCH_MS),
        "sample_dir": str(SAMPLE),
        "reference": str(state / "reference.txt"),
    }
    (state / "servers.env").write_text("".join(f"{k}={v}\n" for k, v in env_lines.items()))
    for client in clients.values():
        client.close()


def stop(state: Path, quiet: bool = False) -> None:
    pids_file = state / "pids"
    if not pids_file.exists():
        return
    pids = [int(p) for p in pids_file.read_text().split()]
    for pid in pids:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + 30
    for pid in pids:
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            _reap(pid)
            time.sleep(0.1)
        else:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    pids_file.unlink()
    if not quiet:
        say(f"stopped {len(pids)} servers")


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("action", choices=("start", "stop"))
    parser.add_argument("--state", type=Path, required=True)
    args = parser.parse_args()
    (start if args.action == "start" else stop)(args.state)
    return 0


if __name__ == "__main__":
    sys.exit(main())
