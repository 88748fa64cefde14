"""``e3grasp serve``: settings → one detector + one batcher → REST (uvicorn) and gRPC in one event loop.

Start-up order: load weights (missing/corrupt → exit code 3 with a clear message, before binding any
port) → bind both servers (liveness answers from here on) → warm up every batch size in the inference
thread → ready (``/readyz`` 200, gRPC readiness SERVING).

SIGTERM/SIGINT: readiness and gRPC health go NOT_SERVING (requests are still served for
``shutdown_delay_s``, so load balancers can take the pod out first), then both servers stop accepting,
in-flight requests finish (up to ``drain_timeout_s``), the batcher stops and the process exits 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import uvicorn
from pydantic import ValidationError

from service.config import ServiceSettings, parse_settings

log = logging.getLogger("e3grasp.serve")

EXIT_BAD_SETTINGS = 2
EXIT_BAD_WEIGHTS = 3
EXIT_BIND_FAILED = 4


class JsonFormatter(logging.Formatter):
    """One JSON object per log line (ts, level, logger, msg), for log shippers."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "ts": round(record.created, 3),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry)


def configure_logging(level: str) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logging.getLogger(name).handlers[:] = []
        logging.getLogger(name).propagate = True


class WeightsLoadError(RuntimeError):
    """The detector could not be built from the configured weights."""


def load_detector(settings: ServiceSettings) -> Any:
    """Build the detector the settings ask for.

    Raises:
        WeightsLoadError: missing, corrupt or mismatched weights, or an unavailable device.
    """
    import torch

    from model.detector import GraspDetector
    from model.precision import runs_torch_fp32
    from model.weights import WeightsError

    torch.set_num_threads(settings.num_threads)
    # The fp32 dense graph is traced only where it will run (load_backend may replace the dense pass).
    freeze = runs_torch_fp32(settings.precision, settings.device, settings.backend)
    try:
        if settings.random_init:
            size = settings.input_size or (640, 360)
            return GraspDetector.random_init(
                settings.variant, settings.seed, settings.device, size, freeze, settings.regions
            )
        if settings.weights is not None and not Path(settings.weights).is_file():
            raise WeightsLoadError(f"weights file {settings.weights!r} does not exist or is not a file")
        return GraspDetector.from_weights(
            settings.weights, settings.device, settings.input_size, freeze, settings.regions
        )
    except (WeightsError, OSError, ValueError, KeyError) as err:
        raise WeightsLoadError(str(err)) from err


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handling: the process-level drain below owns SIGTERM."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


def load_backend(detector: Any, settings: ServiceSettings) -> Any:
    """Switch the detector to the configured network runtime (``--backend onnx``: onnxruntime) and precision.

    ``--precision bf16|int8`` (``model/precision.py``) applies to the torch backend; int8's quantised graph
    is cached in ``--onnx-dir`` when one is given. ``auto`` (the default) is bf16 on a CPU with native
    bfloat16, else fp32 in onnxruntime where it is installed (graphs cached per model, in ``--onnx-dir`` or
    under ``$E3GRASP_CACHE_DIR``), else fp32 in torch.

    Raises:
        WeightsLoadError: the ONNX graphs are missing, unreadable or do not fit the model.
    """
    if settings.backend == "onnx":
        from model.onnx_backend import OnnxBackendError, use_onnx_backend

        try:
            return use_onnx_backend(detector, settings.onnx_dir, threads=settings.num_threads)
        except OnnxBackendError as err:
            raise WeightsLoadError(f"onnx backend: {err}") from err
    from model.precision import PrecisionError, apply_precision

    cache = Path(settings.onnx_dir) if settings.onnx_dir else None
    try:
        return apply_precision(detector, settings.precision, cache_dir=cache, threads=settings.num_threads)
    except PrecisionError as err:
        raise WeightsLoadError(f"precision {settings.precision}: {err}") from err


async def serve(settings: ServiceSettings, detector: Any) -> int:
    """Run both servers until SIGTERM/SIGINT, then drain. Returns the exit code."""
    from service.core import GraspService
    from service.grpc.server import GrpcServer
    from service.rest.app import create_app
    from service.security import uvicorn_ssl_options

    service = GraspService(detector, settings)
    grpc_server = GrpcServer(service, settings)
    http = _Uvicorn(
        uvicorn.Config(
            create_app(service),
            host=settings.host,
            port=settings.http_port,
            lifespan="off",
            http=settings.http_impl,
            access_log=False,
            log_config=None,
            timeout_graceful_shutdown=int(max(1, settings.drain_timeout_s)),
            **uvicorn_ssl_options(settings.tls_cert_file, settings.tls_key_file),
        )
    )
    try:
        await grpc_server.start()
    except (OSError, RuntimeError) as err:
        log.error("cannot bind gRPC port %s: %s", settings.grpc_port, err)
        return EXIT_BIND_FAILED
    http_task = asyncio.create_task(http.serve(), name="uvicorn")
    while not http.started:
        if http_task.done():
            log.error("cannot start the HTTP server on port %s", settings.http_port)
            await grpc_server.drain(0)
            return EXIT_BIND_FAILED
        await asyncio.sleep(0.02)
    log.info("listening: http %s:%s, grpc %s", settings.host, settings.http_port, grpc_server.address)

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)

    await service.start()  # warm-up runs in the inference thread; /livez and health answer meanwhile
    await grpc_server.set_ready()
    log.info("ready: model %s, batch <= %d, delay %.1f ms", service.model_id, settings.max_batch_size,
             settings.max_delay_ms)  # fmt: skip

    stopper = asyncio.create_task(stop.wait())
    await asyncio.wait({stopper, http_task}, return_when=asyncio.FIRST_COMPLETED)
    started = time.monotonic()
    log.info("draining: not ready; finishing in-flight requests (up to %.0f s)", settings.drain_timeout_s)
    service.begin_drain()
    await grpc_server.mark_not_serving()
    if settings.shutdown_delay_s:
        await asyncio.sleep(settings.shutdown_delay_s)  # endpoints see not-ready before we stop accepting
    http.should_exit = True
    await asyncio.gather(grpc_server.drain(settings.drain_timeout_s), http_task, return_exceptions=True)
    await service.stop()
    stopper.cancel()
    log.info("stopped after %.2f s of draining", time.monotonic() - started)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``e3grasp serve``; returns the process exit code."""
    try:
        settings = parse_settings(argv)
    except ValidationError as err:
        sys.stderr.write(f"e3grasp serve: invalid settings: {err}\n")
        return EXIT_BAD_SETTINGS
    configure_logging(settings.log_level)
    try:
        detector = load_backend(load_detector(settings), settings)
    except WeightsLoadError as err:
        sys.stderr.write(f"e3grasp serve: cannot load weights: {err}\n")
        return EXIT_BAD_WEIGHTS
    return asyncio.run(serve(settings, detector))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
