"""Soak / load run against a real ``e3grasp serve`` on loopback; prints one JSON report.

Starts the service (random-init tiny network at 160x96 unless told otherwise), sends ``--requests``
detect calls at ``--concurrency`` through the real clients, round-robin over ``--transports``:

* ``rest``: REST raw body (``GraspClient``);
* ``grpc``: gRPC unary (``GraspGrpcClient.detect``);
* ``stream``: gRPC bidirectional stream (``GraspGrpcClient.stream``), one frame per stream call;
* ``shm``: same-host shared memory (``shared_memory=True``), alternating a REST and a gRPC client
  (reported as ``shm-rest`` and ``shm-grpc``); the started server gets ``--shared-memory``.

It reports requests sent / succeeded / rejected (503, RESOURCE_EXHAUSTED: the server said "not now")
/ failed (anything else, by kind), p50 / p90 / p99 latency (overall and per transport), the server's
RSS before and after, and, with ``shm``, that the run left no ``/dev/shm/e3grasp_*`` segment and no
region registered on the server. ``tests/deploy/test_reliability.py`` imports these helpers for its
CI-sized runs.

    .venv/bin/python scripts/soak.py --requests 10000 --concurrency 32         # the long run
    .venv/bin/python scripts/soak.py --transports rest,grpc --requests 3000    # the byte paths only
    .venv/bin/python scripts/soak.py --url http://host:8000 --target host:50051  # an already running server
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from e3grasp_client import (  # noqa: E402 - after the path fix above
    Frame,
    GraspClient,
    GraspGrpcClient,
    Overloaded,
    RetryPolicy,
    ServerUnavailable,
)
from e3grasp_client._result import DetectResult  # noqa: E402

NO_RETRY = RetryPolicy(max_attempts=1)
START_TIMEOUT_S = 240.0
TRANSPORTS = ("rest", "grpc", "stream", "shm")
# What each transport is reported as: the shared-memory requests alternate a REST and a gRPC client.
TRANSPORT_LABELS = {"rest": ("rest",), "grpc": ("grpc",), "stream": ("stream",), "shm": ("shm-rest", "shm-grpc")}
SHM_DIR = Path("/dev/shm")
SHM_PREFIX = "e3grasp_"  # the clients' regions: /dev/shm/e3grasp_<pid>_<random> (e3grasp_client.shared_memory)
SHM_MAX_REGIONS = 64  # regions a server keeps registered at once (service.shared_memory.DEFAULT_MAX_REGIONS)


def free_port() -> int:
    """A currently free loopback TCP port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    """Resident set size of a process in MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


@dataclass
class ServerProcess:
    """A running ``e3grasp serve`` child process on loopback ports."""

    proc: subprocess.Popen
    http_port: int
    grpc_port: int
    log: IO[str]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.grpc_port}"

    def log_tail(self, chars: int = 4000) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()[-chars:]

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> ServerProcess:
        """Block until ``/readyz`` answers 200; raises with the server log if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"e3grasp serve exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"e3grasp serve not ready after {timeout_s} s:\n{self.log_tail()}")

    def rss_mb(self) -> float:
        return rss_mb(self.proc.pid)

    def metric(self, name: str) -> float:
        """Sum of every sample of one metric on ``/metrics`` (all label sets)."""
        from prometheus_client.parser import text_string_to_metric_families

        text = httpx.get(f"{self.url}/metrics", timeout=5.0).text
        return sum(s.value for fam in text_string_to_metric_families(text) for s in fam.samples if s.name == name)

    def terminate(self, timeout_s: float = 60.0) -> int:
        """SIGTERM, wait for the drain; SIGKILL only if it overruns. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode


def launch_server(log_path: Path, *flags: str, size: str = "160x96", variant: str = "tiny") -> ServerProcess:
    """Start ``e3grasp serve --random-init`` on free loopback ports (returns without waiting for ready)."""
    http_port, grpc_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--random-init", "--variant", variant, "--input-size", size]
    cmd += ["--host", "127.0.0.1", "--http-port", str(http_port), "--grpc-port", str(grpc_port)]
    cmd += ["--num-threads", "1", *flags]
    log = log_path.open("w")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    return ServerProcess(proc, http_port, grpc_port, log)


def load_frame(width: int = 160, height: int = 96, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """A small tabletop frame: table at 0.7 m with two boxes; (rgb uint8, depth uint16 mm, intrinsics)."""
    rng = np.random.default_rng(seed)
    depth = np.full((height, width), 700, np.uint16)
    rgb = rng.integers(60, 120, (height, width, 3), dtype=np.uint8)
    depth[height // 4 : height // 2, width // 4 : width // 2] = 630
    rgb[height // 4 : height // 2, width // 4 : width // 2] = (200, 40, 40)
    depth[height // 2 : 3 * height // 4, width // 2 : 3 * width // 4] = 650
    f = 0.9 * width
    return rgb, depth, {"fx": f, "fy": f, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5}


FrameTuple = tuple[np.ndarray, np.ndarray, dict[str, float]]


def raw_rest_request(frame: FrameTuple | None = None) -> tuple[bytes, dict[str, str]]:
    """(body, headers) of a raw ``POST /v1/grasps`` (JSON header + raw RGB + raw uint16 depth), built by hand."""
    rgb, depth, k = frame or load_frame()
    meta = {"intrinsics": k, "depth_scale": 0.001, "height": rgb.shape[0], "width": rgb.shape[1],
            "rgb_encoding": "raw", "depth_encoding": "raw", "depth_dtype": "uint16"}  # fmt: skip
    header = json.dumps(meta).encode()
    headers = {"Content-Type": "application/octet-stream", "X-Header-Length": str(len(header))}
    return header + rgb.tobytes() + depth.astype("<u2").tobytes(), headers


def shm_segments(prefix: str = SHM_PREFIX) -> set[str]:
    """Names of the POSIX shared-memory segments under ``/dev/shm`` that start with ``prefix``."""
    return {p.name for p in SHM_DIR.glob(f"{prefix}*")}


def parse_transports(text: str) -> tuple[str, ...]:
    """``"rest,grpc,stream,shm"`` as a tuple, checked against :data:`TRANSPORTS` (order kept)."""
    chosen = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [t for t in chosen if t not in TRANSPORTS]
    if unknown or not chosen:
        raise ValueError(f"transports must be a comma-separated subset of {','.join(TRANSPORTS)}, got {text!r}")
    return chosen


@dataclass
class LoadReport:
    """What one load run saw, client side.

    ``by_transport`` and ``failures`` are keyed by the reported transport (``rest``, ``grpc``,
    ``stream``, ``shm-rest``, ``shm-grpc``). The ``shm_*`` fields are filled only when ``shm`` ran.
    """

    sent: int = 0
    succeeded: int = 0
    rejected: int = 0
    failed: int = 0
    failures: Counter = field(default_factory=Counter)
    by_transport: dict[str, Counter] = field(default_factory=dict)
    latencies_ms: list[float] = field(default_factory=list)
    latencies_by_transport: dict[str, list[float]] = field(default_factory=dict)
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (monotonic start, transport, outcome)
    wall_s: float = 0.0
    shm_segments_before: int | None = None  # every /dev/shm/e3grasp_* (other processes' included)
    shm_segments_after: int | None = None
    shm_segments_left: int | None = None  # this process's segments that appeared during the run and remain
    shm_regions_left_on_server: int | None = None  # this process's regions still registered on the server
    shm_requests_read_by_server: int | None = None  # detect requests the server read from this run's regions

    def percentile(self, q: float, transport: str | None = None) -> float:
        """The ``q``-th percentile of successful latencies (of one transport, when given), in ms."""
        values = self.latencies_ms if transport is None else self.latencies_by_transport.get(transport, [])
        if not values:
            return float("nan")
        ordered = sorted(values)
        return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready numbers."""
        out: dict[str, Any] = {
            "sent": self.sent,
            "succeeded": self.succeeded,
            "rejected": self.rejected,
            "failed": self.failed,
            "failures": dict(self.failures),
            "by_transport": {k: dict(v) for k, v in self.by_transport.items()},
            "latency_ms_p50": round(self.percentile(50), 1),
            "latency_ms_p90": round(self.percentile(90), 1),
            "latency_ms_p99": round(self.percentile(99), 1),
            "latency_ms_max": round(max(self.latencies_ms, default=float("nan")), 1),
            "latency_ms_by_transport": {
                t: {"p50": round(self.percentile(50, t), 1), "p99": round(self.percentile(99, t), 1)}
                for t in self.by_transport
            },
            "wall_s": round(self.wall_s, 2),
            "throughput_rps": round(self.succeeded / self.wall_s, 1) if self.wall_s else 0.0,
        }
        if self.shm_segments_before is not None:
            out |= {
                "shm_segments_before": self.shm_segments_before,
                "shm_segments_after": self.shm_segments_after,
                "shm_segments_left_by_run": self.shm_segments_left,
                "shm_regions_left_on_server": self.shm_regions_left_on_server,
                "shm_requests_read_by_server": self.shm_requests_read_by_server,
            }
        return out


class WorkerClients:
    """One worker's clients, each built on first use (no retries, so every rejection is counted).

    ``rest`` / ``grpc`` are the byte-path clients (the gRPC one also carries the streams); ``shm-rest`` /
    ``shm-grpc`` are built with ``shared_memory=True`` and unlink their regions on :meth:`close`.
    """

    def __init__(self, url: str, target: str, *, timeout_s: float, api_key: str | None) -> None:
        self.url = url
        self.headers = {"X-API-Key": api_key} if api_key else None
        rest_kw: dict[str, Any] = {"timeout_s": timeout_s, "retry": NO_RETRY, "headers": self.headers}
        grpc_kw: dict[str, Any] = {"timeout_s": timeout_s, "retry": NO_RETRY, "api_key": api_key}
        self._factories: dict[str, Any] = {
            "rest": lambda: GraspClient(url, **rest_kw),
            "grpc": lambda: GraspGrpcClient(target, **grpc_kw),
            "shm-rest": lambda: GraspClient(url, shared_memory=True, **rest_kw),
            "shm-grpc": lambda: GraspGrpcClient(target, shared_memory=True, **grpc_kw),
        }
        self._clients: dict[str, GraspClient | GraspGrpcClient] = {}

    def get(self, kind: str) -> GraspClient | GraspGrpcClient:
        """The worker's client of ``kind`` (``rest``, ``grpc``, ``shm-rest``, ``shm-grpc``)."""
        if kind not in self._clients:
            self._clients[kind] = self._factories[kind]()
        return self._clients[kind]

    def shm_requests_read(self) -> int:
        """Detect requests the server has read from this worker's shared-memory regions (before close)."""
        total = 0
        for kind in ("shm-rest", "shm-grpc"):
            client = self._clients.get(kind)
            pool = getattr(client, "_shm_pool", None)  # the client's slot pool (e3grasp_client.shared_memory)
            name = pool.region_name if pool is not None else None
            if name is None:
                continue
            try:
                reply = httpx.get(f"{self.url}/v1/shared-memory/{name}", headers=self.headers, timeout=10.0)
            except httpx.HTTPError:
                continue  # the server is gone (e.g. a SIGTERM run): nothing to read
            if reply.status_code == 200:
                total += sum(r["requests"] for r in reply.json()["regions"])
        return total

    def close(self) -> None:
        """Close every client built (the shared-memory ones unregister and unlink their regions)."""
        for client in self._clients.values():
            client.close()
        self._clients.clear()


def send_one(clients: WorkerClients, label: str, frame: FrameTuple, request_id: str, timeout_s: float) -> str:
    """One detect call over ``label``; its outcome: ``ok``, ``rejected``, ``refused`` or ``failed:<kind>``.

    Only ``Overloaded`` (503, RESOURCE_EXHAUSTED with retry-after; on a stream, a result whose ``.error``
    is RESOURCE_EXHAUSTED) is a rejection. ``refused``: the REST client could not open a connection, so
    nothing was sent (a closed listener). A success must echo ``request_id``.
    """
    rgb, depth, k = frame
    result: DetectResult
    try:
        if label == "stream":
            client = clients.get("grpc")
            assert isinstance(client, GraspGrpcClient)
            one = Frame(rgb, depth, k, depth_scale=0.001, request_id=request_id, options={"top_k": 10})
            results = list(client.stream([one], timeout_s=timeout_s))
            if len(results) != 1:
                return f"failed:StreamGave{len(results)}Results"
            result = results[0]
            if result.error is not None:
                return "rejected" if isinstance(result.error, Overloaded) else f"failed:{type(result.error).__name__}"
            if result.dropped_request_ids:
                return "failed:StreamDroppedFrames"
        else:
            result = clients.get(label).detect(rgb, depth, k, depth_scale=0.001, request_id=request_id, top_k=10)
    except Overloaded:
        return "rejected"
    except ServerUnavailable as err:
        return "refused" if isinstance(err.__cause__, httpx.ConnectError) else "failed:ServerUnavailable"
    except Exception as err:  # noqa: BLE001 - every other error kind is counted, not raised
        return f"failed:{type(err).__name__}"
    return "ok" if result.request_id == request_id else "failed:WrongRequestId"


def run_load(
    url: str,
    target: str,
    requests: int,
    concurrency: int,
    *,
    transports: Sequence[str] = ("rest", "grpc"),
    timeout_s: float = 30.0,
    frame: FrameTuple | None = None,
    api_key: str | None = None,
) -> LoadReport:
    """Send ``requests`` detect calls with ``concurrency`` worker threads, round-robin over ``transports``.

    Args:
        url, target: the server's REST URL and gRPC ``host:port``.
        requests: detect calls in all.
        concurrency: worker threads; each owns its clients (:class:`WorkerClients`) and closes them.
        transports: a subset of :data:`TRANSPORTS`; ``shm`` needs a server started with ``--shared-memory``
            and alternates a REST and a gRPC shared-memory client.
        timeout_s: each call's deadline.
        frame: (rgb, depth, intrinsics); default :func:`load_frame`.
        api_key: sent on both transports.

    Returns:
        The run's :class:`LoadReport`; only ``Overloaded`` counts as a rejection, every other error is a
        failure keyed ``<transport>:<kind>``.

    Raises:
        ValueError: an unknown transport, or ``shm`` with more workers than the server has regions for.
    """
    transports = parse_transports(",".join(transports))
    use_shm = "shm" in transports
    if use_shm and 2 * concurrency > SHM_MAX_REGIONS:
        raise ValueError(f"shm: {concurrency} workers x 2 regions exceed the server's {SHM_MAX_REGIONS} regions")
    frame = frame or load_frame()
    labels = [label for t in transports for label in TRANSPORT_LABELS[t]]
    report = LoadReport(by_transport={t: Counter() for t in labels}, latencies_by_transport={t: [] for t in labels})
    lock = threading.Lock()
    counter = iter(range(requests))
    own_prefix = f"{SHM_PREFIX}{os.getpid()}_"
    own_before = shm_segments(own_prefix)
    shm_read = 0
    if use_shm:
        report.shm_segments_before = len(shm_segments())

    def label_of(i: int) -> str:
        options = TRANSPORT_LABELS[transports[i % len(transports)]]
        return options[(i // len(transports)) % len(options)]

    def worker() -> None:
        nonlocal shm_read
        clients = WorkerClients(url, target, timeout_s=timeout_s, api_key=api_key)
        try:
            while True:
                with lock:
                    i = next(counter, None)
                if i is None:
                    break
                label = label_of(i)
                started = time.monotonic()
                outcome = send_one(clients, label, frame, str(i), timeout_s)
                elapsed_ms = (time.monotonic() - started) * 1000.0
                with lock:
                    report.events.append((started, label, outcome))
                    report.sent += 1
                    report.by_transport[label][outcome.split(":")[0]] += 1
                    if outcome == "ok":
                        report.succeeded += 1
                        report.latencies_ms.append(elapsed_ms)
                        report.latencies_by_transport[label].append(elapsed_ms)
                    elif outcome == "rejected":
                        report.rejected += 1
                    else:
                        report.failed += 1
                        report.failures[f"{label}:{outcome.split(':', 1)[-1]}"] += 1  # a refusal counts too
            if use_shm:
                read = clients.shm_requests_read()
                with lock:
                    shm_read += read
        finally:
            clients.close()

    started = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        for f in [pool.submit(worker) for _ in range(concurrency)]:
            f.result()
    report.wall_s = time.perf_counter() - started
    if use_shm:
        report.shm_segments_after = len(shm_segments())
        report.shm_segments_left = len(shm_segments(own_prefix) - own_before)
        report.shm_requests_read_by_server = shm_read
        headers = {"X-API-Key": api_key} if api_key else None
        try:
            regions = httpx.get(f"{url}/v1/shared-memory", headers=headers, timeout=10.0).json()["regions"]
            report.shm_regions_left_on_server = sum(r["name"].startswith(own_prefix) for r in regions)
        except (httpx.HTTPError, KeyError, ValueError):
            pass  # unknown (left None): the server is gone or did not answer with a status
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Run the soak; exit 0 when nothing failed, nothing leaked and RSS grew less than the limit."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--requests", type=int, default=3000)
    p.add_argument("--concurrency", type=int, default=32)
    p.add_argument("--transports", default=",".join(TRANSPORTS), help="comma-separated subset of %(default)s")
    p.add_argument("--warmup-requests", type=int, default=64, help="sent before the RSS 'before' reading")
    p.add_argument("--max-rss-growth-mb", type=float, default=50.0, help="the run fails above this RSS growth")
    p.add_argument("--url", default=None, help="use a running server's REST URL (no server is started)")
    p.add_argument("--target", default=None, help="its gRPC host:port (with --url)")
    p.add_argument("--size", default="160x96", help="network input size of the started server")
    p.add_argument("--variant", default="tiny")
    p.add_argument("--backend", default=None, help="pass --backend to the started server (torch/onnx)")
    p.add_argument("--server-flag", action="append", default=[], help="extra flag for the started server")
    p.add_argument("--log", default="/tmp/e3grasp-soak-server.log")
    args = p.parse_args(list(argv) if argv is not None else None)
    try:
        transports = parse_transports(args.transports)
    except ValueError as err:
        p.error(str(err))
    if "shm" in transports and 2 * args.concurrency > SHM_MAX_REGIONS:
        p.error(f"shm: --concurrency {args.concurrency} x 2 regions exceed the server's {SHM_MAX_REGIONS}")

    server = None
    flags = ["--max-batch-size", "8", "--max-delay-ms", "5", "--max-queue-size", "64", *args.server_flag]
    if args.backend:
        flags += ["--backend", args.backend]
    if "shm" in transports and "--shared-memory" not in flags:
        flags.append("--shared-memory")
    if args.url:
        url, target = args.url, args.target or "127.0.0.1:50051"
    else:
        server = launch_server(Path(args.log), *flags, size=args.size, variant=args.variant).wait_ready()
        url, target = server.url, server.target
    try:
        width, height = (int(v) for v in args.size.split("x"))
        frame = load_frame(width, height)
        run_load(url, target, args.warmup_requests, min(args.concurrency, 8), transports=transports, frame=frame)
        rss_before = server.rss_mb() if server else None
        report = run_load(url, target, args.requests, args.concurrency, transports=transports, frame=frame)
        rss_after = server.rss_mb() if server else None
        out: dict[str, Any] = {"benchmark": "soak", "concurrency": args.concurrency, "transports": list(transports)}
        out |= report.as_dict()
        ok = report.failed == 0
        if "shm" in transports:  # nothing left in /dev/shm, nothing registered (an unknown count fails too)
            ok = ok and report.shm_segments_left == 0 and report.shm_regions_left_on_server == 0
        if server is not None and rss_before is not None and rss_after is not None:
            out["server_rss_mb_before"] = round(rss_before, 1)
            out["server_rss_mb_after"] = round(rss_after, 1)
            out["server_rss_growth_mb"] = round(rss_after - rss_before, 1)
            out["server_batches"] = server.metric("e3grasp_batch_size_count")
            out["server_frames_computed"] = server.metric("e3grasp_batch_size_sum")
            ok = ok and rss_after - rss_before < args.max_rss_growth_mb
            out["server_exit_code"] = server.terminate()
            ok = ok and out["server_exit_code"] == 0
        out["passed"] = ok
        print(json.dumps(out, indent=2))  # noqa: T201 - the script's output
        return 0 if ok else 1
    finally:
        if server is not None and server.proc.poll() is None:
            server.terminate()


if __name__ == "__main__":
    sys.exit(main())
