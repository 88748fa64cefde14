"""Service settings: one pydantic-settings model read from ``E3GRASP_*`` environment variables and CLI flags.

CLI flags are built from the same fields (``max_batch_size`` → ``--max-batch-size``) and win over the
environment; validators refuse unsafe values at startup, before any weights are loaded.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from model.config import MAX_INFERENCE_REGIONS

# 1280x720 RGB (2.76 MB) + uint16 depth (1.84 MB) = 4.6 MB, over gRPC's 4 MiB default; 32 MiB leaves room
# for masks and float32 depth at that size and for 1920x1080 frames.
DEFAULT_MAX_REQUEST_BYTES = 32 * 1024 * 1024

# Extra flag spellings the CLI uses.
FLAG_ALIASES: dict[str, list[str]] = {"max_queue_size": ["--max-queue"], "max_delay_ms": ["--max-queue-delay-ms"]}


class ServiceSettings(BaseSettings):
    """Everything ``e3grasp serve`` can be told. Environment: ``E3GRASP_<FIELD>`` (e.g. E3GRASP_HTTP_PORT)."""

    model_config = SettingsConfigDict(env_prefix="E3GRASP_", env_ignore_empty=True, extra="forbid")

    host: str = Field("0.0.0.0", description="address both servers bind")
    http_port: int = Field(8000, ge=1, le=65535, description="REST port")
    grpc_port: int = Field(50051, ge=1, le=65535, description="gRPC port")
    weights: str | None = Field(None, description="safetensors weights file (default: the bundled ones)")
    random_init: bool = Field(False, description="serve an untrained network (tests, benchmarks)")
    variant: str = Field("s0", description="network variant for --random-init")
    seed: int = Field(0, description="seed for --random-init")
    input_size: tuple[int, int] | None = Field(
        None, description="network input WIDTHxHEIGHT for --random-init (default: the model's, 640x360)"
    )
    regions: int | None = Field(
        None,
        ge=1,
        le=MAX_INFERENCE_REGIONS,
        description="region centres per frame (default: the model's, 64); fewer is faster and finds fewer "
        "grasps: the model card's cost table has both",
    )
    device: Literal["cpu", "cuda"] = Field("cpu", description="inference device")
    num_threads: int = Field(2, ge=1, le=256, description="torch intra-op threads of the inference worker")
    backend: Literal["torch", "onnx"] = Field("torch", description="network runtime: torch, or onnxruntime (CPU)")
    onnx_dir: str | None = Field(
        None,
        description="folder of exported onnxruntime graphs for --backend onnx, precision int8 and auto's "
        "onnxruntime path (exported there at start-up when it lacks this model's)",
    )
    precision: Literal["auto", "fp32", "bf16", "int8"] = Field(
        "auto",
        description="dense-pass precision: auto (bf16 on CPUs with native bf16, else fp32 in onnxruntime where "
        "installed), fp32 (torch), bf16 "
        "(AMX/AVX-512 BF16 CPUs) or int8 (onnxruntime, CPU)",
    )
    max_batch_size: int = Field(4, ge=1, le=64, description="most frames per network call")
    max_delay_ms: float = Field(
        5.0, ge=0, le=10_000, description="batch wait, from its first request (none after a quiet spell this long)"
    )
    max_queue_size: int = Field(32, ge=1, le=100_000, description="waiting frames before 503 / RESOURCE_EXHAUSTED")
    request_timeout_ms: float = Field(30_000, gt=0, le=600_000, description="deadline of a request that brings none")
    max_request_bytes: int = Field(
        DEFAULT_MAX_REQUEST_BYTES, ge=1024, le=1 << 30, description="largest request body / gRPC message"
    )
    max_image_pixels: int = Field(
        4096 * 4096, ge=64, le=1 << 28, description="largest decoded image (guards PNG/JPEG bombs)"
    )
    api_key: SecretStr | None = Field(
        None, description="require this key (REST X-API-Key / gRPC x-api-key); prefer E3GRASP_API_KEY over the flag"
    )
    tls_cert_file: str | None = Field(None, description="PEM certificate chain: serve HTTPS and gRPC over TLS")
    tls_key_file: str | None = Field(None, description="PEM private key of --tls-cert-file")
    tls_client_ca_file: str | None = Field(None, description="PEM CA bundle: gRPC requires client certificates")
    drain_timeout_s: float = Field(30.0, ge=0, le=3600, description="SIGTERM: wait this long for in-flight work")
    shutdown_delay_s: float = Field(
        0.0, ge=0, le=600, description="SIGTERM: report not-ready but keep serving this long before draining"
    )
    shared_memory: bool = Field(
        False, description="accept same-host shared-memory frames (/dev/shm regions of this server's user)"
    )
    warmup: bool = Field(True, description="run a warm-up pass at each batch size before ready")
    debug_batch_delay_ms: float = Field(
        0.0, ge=0, le=60_000, description="sleep before each batch (drills/tests only; keep 0)"
    )
    http_impl: Literal["auto", "h11", "httptools"] = Field(
        "auto", description="uvicorn HTTP parser (auto = httptools when installed)"
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")

    @field_validator("input_size", mode="before")
    @classmethod
    def _parse_size(cls, value: Any) -> Any:
        if isinstance(value, str):
            parts = value.lower().replace(",", "x").split("x")
            if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
                raise ValueError(f"must look like 640x360 (WIDTHxHEIGHT), got {value!r}")
            return (int(parts[0]), int(parts[1]))
        return value

    @field_validator("input_size")
    @classmethod
    def _check_size(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and not (32 <= value[0] <= 4096 and 32 <= value[1] <= 4096):
            raise ValueError(f"each side must be in [32, 4096], got {value}")
        return value

    @model_validator(mode="after")
    def _check_combination(self) -> ServiceSettings:
        if self.random_init and self.weights:
            raise ValueError("give either --weights or --random-init, not both")
        if self.http_port == self.grpc_port:
            raise ValueError(f"http_port and grpc_port must differ, both are {self.http_port}")
        if bool(self.tls_cert_file) != bool(self.tls_key_file):
            raise ValueError("tls_cert_file and tls_key_file must be given together")
        if self.tls_client_ca_file and not self.tls_cert_file:
            raise ValueError("tls_client_ca_file needs tls_cert_file and tls_key_file")
        for name in ("tls_cert_file", "tls_key_file", "tls_client_ca_file"):
            path = getattr(self, name)
            if path and not Path(path).is_file():
                raise ValueError(f"{name}: {path!r} does not exist or is not a file")
        if self.api_key is not None and not self.api_key.get_secret_value():
            raise ValueError("api_key must not be empty (unset it to disable the check)")
        if self.backend == "onnx" and self.device != "cpu":
            raise ValueError("backend onnx runs on the CPU; use device cpu or backend torch")
        if self.precision in ("bf16", "int8") and self.backend == "onnx":
            raise ValueError("precision bf16/int8 applies to backend torch (int8 brings its own onnxruntime graph)")
        if self.precision == "int8" and self.device != "cpu":
            raise ValueError("precision int8 runs on the CPU; use device cpu")
        return self

    @property
    def readiness_service(self) -> str:
        """The grpc.health.v1 service name that reports readiness ("" reports liveness)."""
        from e3grasp_client.wire import SERVICE_NAME  # protobuf loads only when gRPC asks

        return SERVICE_NAME


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser with one flag per settings field; unset flags leave env/defaults in charge."""
    parser = argparse.ArgumentParser(
        prog="e3grasp serve",
        description="Run the e3grasp REST + gRPC grasp-detection service. Every flag also reads "
        "E3GRASP_<NAME> from the environment (e.g. E3GRASP_MAX_BATCH_SIZE).",
    )
    for name, info in ServiceSettings.model_fields.items():
        flags = ["--" + name.replace("_", "-"), *FLAG_ALIASES.get(name, [])]
        help_ = f"{info.description} (default: {info.default})"
        if info.annotation is bool:
            parser.add_argument(*flags, dest=name, action=argparse.BooleanOptionalAction, default=None, help=help_)
        else:
            parser.add_argument(*flags, dest=name, default=None, help=help_)
    return parser


def parse_settings(argv: Sequence[str] | None = None) -> ServiceSettings:
    """Settings from CLI flags over ``E3GRASP_*`` environment variables over defaults.

    Raises:
        SystemExit: bad flag syntax (argparse).
        pydantic.ValidationError: a value is out of range; the message names the field.
    """
    args = build_parser().parse_args(list(argv or []))
    given = {k: v for k, v in vars(args).items() if v is not None}
    return ServiceSettings(**given)
