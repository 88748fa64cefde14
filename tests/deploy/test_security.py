"""Hardening against a real server: API key on both transports, TLS (HTTPS + gRPC), the onnxruntime
backend under ``e3grasp serve``, and a source-tree guard against pickle-based loading.

One process serves all of it (``--backend onnx``, ``E3GRASP_API_KEY``, ``--tls-*``) to keep start-up
cost down on 2 cores; the certificate is a throwaway self-signed one made with ``openssl``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import pytest
from e3grasp_client._grpc import build_request
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._proto import grasp_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.deploy.conftest import REPO, soak

API_KEY = "s3cret-key-for-tests"


@pytest.fixture(scope="module")
def tls_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed to make the test certificate")
    folder = tmp_path_factory.mktemp("tls")
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
         "-days", "1", "-subj", "/CN=localhost", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


@pytest.fixture(scope="module")
def secure_server(
    tls_files: tuple[Path, Path], onnx_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[object]:
    cert, key = tls_files
    logs = tmp_path_factory.mktemp("secure-serve")
    os.environ["E3GRASP_API_KEY"] = API_KEY  # the recommended way: the key never shows in `ps`
    try:
        server = soak.launch_server(
            logs / "secure.log", "--backend", "onnx", "--onnx-dir", str(onnx_dir),
            "--tls-cert-file", str(cert), "--tls-key-file", str(key), "--max-batch-size", "2",
        )  # fmt: skip
    finally:
        del os.environ["E3GRASP_API_KEY"]
    try:
        yield server
    finally:
        server.terminate()


@pytest.fixture(scope="module")
def https(secure_server, tls_files) -> Iterator[httpx.Client]:  # noqa: ANN001
    ctx = ssl.create_default_context(cafile=str(tls_files[0]))
    base = f"https://localhost:{secure_server.http_port}"
    with httpx.Client(base_url=base, verify=ctx, timeout=30) as client:
        wait_ready_https(client, secure_server)
        yield client


def wait_ready_https(client: httpx.Client, server) -> None:  # noqa: ANN001
    deadline = time.monotonic() + soak.START_TIMEOUT_S
    while time.monotonic() < deadline:
        if server.proc.poll() is not None:
            pytest.fail(f"server exited {server.proc.returncode}:\n{server.log_tail()}")
        try:
            if client.get("/readyz").status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.3)
    pytest.fail(f"secure server not ready:\n{server.log_tail()}")


@pytest.fixture(scope="module")
def channel(secure_server, tls_files, https) -> Iterator[grpc.Channel]:  # noqa: ANN001, ARG001 - https: wait for ready
    creds = grpc.ssl_channel_credentials(root_certificates=tls_files[0].read_bytes())
    with grpc.secure_channel(f"localhost:{secure_server.grpc_port}", creds) as ch:
        yield ch


# ------------------------------------------------------------------ REST
def test_rest_requires_the_api_key(https: httpx.Client) -> None:
    body, headers = soak.raw_rest_request()
    missing = https.post("/v1/grasps", content=body, headers=headers)
    assert missing.status_code == 401
    assert missing.json()["error"]["code"] == "unauthenticated" and missing.json()["error"]["field"] == "x-api-key"
    wrong = https.post("/v1/grasps", content=body, headers={**headers, "X-API-Key": API_KEY + "x"})
    assert wrong.status_code == 401
    assert https.get("/v1/model").status_code == 401
    ok = https.post("/v1/grasps", content=body, headers={**headers, "X-API-Key": API_KEY})
    assert ok.status_code == 200, ok.text
    bearer = https.post("/v1/grasps", content=body, headers={**headers, "Authorization": f"Bearer {API_KEY}"})
    assert bearer.status_code == 200


def test_probes_and_metrics_stay_open(https: httpx.Client) -> None:
    for path in ("/livez", "/readyz", "/metrics", "/openapi.json"):
        assert https.get(path).status_code == 200, path


def test_rest_is_https_only(secure_server, https) -> None:  # noqa: ANN001, ARG001
    with pytest.raises(httpx.TransportError):
        httpx.get(f"http://127.0.0.1:{secure_server.http_port}/livez", timeout=5)


def test_served_by_onnxruntime(https: httpx.Client) -> None:
    info = https.get("/v1/model", headers={"X-API-Key": API_KEY}).json()
    assert info["model_id"].endswith("+onnx"), info["model_id"]


# ------------------------------------------------------------------ gRPC
def test_grpc_requires_the_api_key(channel: grpc.Channel) -> None:
    stub = pb_grpc.GraspDetectionStub(channel)
    rgb, depth, k = soak.load_frame()
    request = build_request(rgb, depth, k)
    with pytest.raises(grpc.RpcError) as info:
        stub.Detect(request, timeout=30)
    assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as info:
        stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10, metadata=(("x-api-key", "nope"),))
    assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as info:
        list(stub.DetectStream(iter([request]), timeout=30))
    assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
    reply = stub.Detect(request, timeout=30, metadata=(("x-api-key", API_KEY),))
    assert reply.model_id.endswith("+onnx")
    replies = list(stub.DetectStream(iter([request]), timeout=30, metadata=(("authorization", f"Bearer {API_KEY}"),)))
    assert len(replies) == 1 and not replies[0].error.code


def test_grpc_health_stays_open(channel: grpc.Channel) -> None:
    health = health_pb2_grpc.HealthStub(channel)
    reply = health.Check(health_pb2.HealthCheckRequest(service="e3grasp.v1.GraspDetection"), timeout=10)
    assert reply.status == health_pb2.HealthCheckResponse.SERVING


def test_grpc_refuses_plaintext(secure_server, channel) -> None:  # noqa: ANN001, ARG001
    with grpc.insecure_channel(f"127.0.0.1:{secure_server.grpc_port}") as plain:
        with pytest.raises(grpc.RpcError) as info:
            health_pb2_grpc.HealthStub(plain).Check(health_pb2.HealthCheckRequest(), timeout=5)
    assert info.value.code() == grpc.StatusCode.UNAVAILABLE


def test_bad_tls_settings_fail_at_startup(tmp_path: Path, tls_files: tuple[Path, Path]) -> None:
    from pydantic import ValidationError

    from service.config import ServiceSettings

    with pytest.raises(ValidationError, match="tls_cert_file and tls_key_file must be given together"):
        ServiceSettings(tls_cert_file=str(tls_files[0]))
    with pytest.raises(ValidationError, match="tls_key_file.*does not exist"):
        ServiceSettings(tls_cert_file=str(tls_files[0]), tls_key_file=str(tmp_path / "missing.pem"))
    with pytest.raises(ValidationError, match="backend onnx runs on the CPU"):
        ServiceSettings(backend="onnx", device="cuda")
    assert "s3cret" not in repr(ServiceSettings(api_key="s3cret"))  # never logged in clear


# ------------------------------------------------------------------ no pickle anywhere
UNSAFE_LOADING = re.compile(
    r"^\s*(import\s+(pickle|cPickle|dill|cloudpickle)\b|from\s+(pickle|dill|cloudpickle)\s+import)"
    r"|pickle\.loads?\(|torch\.load\(|torch\.jit\.load\(|joblib\.load\(|allow_pickle\s*=\s*True"
    r"|yaml\.(unsafe_)?load\((?![^)]*SafeLoader)|pd\.read_pickle\(",
    re.MULTILINE,
)
SHIPPED_TREES = ("e3grasp", "model", "service", "clients/python/e3grasp_client", "training", "benchmarks", "scripts")


def unsafe_loading_sites(root: Path) -> list[str]:
    hits = []
    for tree in SHIPPED_TREES:
        for path in sorted((root / tree).rglob("*.py")):
            if "_proto" in path.parts:  # generated protobuf code
                continue
            for match in UNSAFE_LOADING.finditer(path.read_text(errors="replace")):
                line = path.read_text(errors="replace")[: match.start()].count("\n") + 1
                hits.append(f"{path.relative_to(root)}:{line}: {match.group(0).strip()}")
    return hits


def test_no_pickle_based_loading_in_shipped_code() -> None:
    assert unsafe_loading_sites(REPO) == []
    assert "safetensors" in (REPO / "model" / "weights.py").read_text()


def test_pickle_guard_catches_planted_usage(tmp_path: Path) -> None:
    bad = tmp_path / "model"
    bad.mkdir()
    (bad / "evil.py").write_text("import pickle\nx = np.load(p, allow_pickle=True)\nw = torch.load(f)\n")
    hits = unsafe_loading_sites(tmp_path)
    assert len(hits) == 3 and hits[0].startswith("model/evil.py:1")


# ------------------------------------------------------------------ the image's HEALTHCHECK, run for real
def healthcheck_command(url: str) -> list[str]:
    """The CPU Dockerfile's HEALTHCHECK CMD with its URL pointed at ``url``."""
    text = (REPO / "docker" / "Dockerfile").read_text()
    cmd = json.loads(text.split("HEALTHCHECK", 1)[1].split("CMD", 1)[1].splitlines()[0])
    assert cmd[:2] == ["e3grasp-client", "probe"]
    exe = str(Path(sys.executable).parent / cmd[0])
    return [exe, *[url if a.startswith("http://127.0.0.1") else a for a in cmd[1:]]]


def test_image_healthcheck_passes_with_the_servers_key(secure_server, tls_files, https) -> None:  # noqa: ANN001, ARG001
    cmd = healthcheck_command(f"https://localhost:{secure_server.http_port}")
    env = {**os.environ, "SSL_CERT_FILE": str(tls_files[0])}
    env.pop("E3GRASP_API_KEY", None)
    without = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert without.returncode == 1 and "model info" in json.loads(without.stdout)["failure"]
    ok = subprocess.run(cmd, env={**env, "E3GRASP_API_KEY": API_KEY}, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert json.loads(ok.stdout)["ready"] is True


# ------------------------------------------------------------------ mutual TLS (in-process gRPC server, no model)
def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True)


@pytest.fixture(scope="module")
def mtls_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("mtls")
    f = {n: d / f"{n}.pem" for n in ("ca", "ca_key", "server", "server_key", "client", "client_key")}
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(f["ca_key"]), "-out", str(f["ca"]),
             "-days", "1", "-subj", "/CN=e3grasp-test-ca")  # fmt: skip
    for who, cn in (("server", "localhost"), ("client", "robot-1")):
        csr = d / f"{who}.csr"
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(f[f"{who}_key"]), "-out", str(csr),
                 "-subj", f"/CN={cn}", "-addext", f"subjectAltName=DNS:{cn}")  # fmt: skip
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(f["ca"]), "-CAkey", str(f["ca_key"]),
                 "-CAcreateserial", "-out", str(f[who]), "-days", "1", "-copy_extensions", "copy")  # fmt: skip
    return f


def test_grpc_mutual_tls_requires_a_client_certificate(mtls_files: dict[str, Path]) -> None:
    import asyncio

    from grpc_health.v1.health import aio as health_aio

    from service.security import grpc_server_credentials

    f = mtls_files

    async def scenario() -> tuple[grpc.StatusCode | None, int]:
        server = grpc.aio.server()
        health = health_aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(health, server)
        creds = grpc_server_credentials(str(f["server"]), str(f["server_key"]), str(f["ca"]))
        port = server.add_secure_port("127.0.0.1:0", creds)
        await server.start()
        await health.set("", health_pb2.HealthCheckResponse.SERVING)
        ca = f["ca"].read_bytes()
        target = f"localhost:{port}"
        try:
            refused = None
            async with grpc.aio.secure_channel(target, grpc.ssl_channel_credentials(ca)) as anonymous:
                try:
                    await health_pb2_grpc.HealthStub(anonymous).Check(health_pb2.HealthCheckRequest(), timeout=5)
                except grpc.aio.AioRpcError as err:
                    refused = err.code()
            client_creds = grpc.ssl_channel_credentials(ca, f["client_key"].read_bytes(), f["client"].read_bytes())
            async with grpc.aio.secure_channel(target, client_creds) as mutual:
                reply = await health_pb2_grpc.HealthStub(mutual).Check(health_pb2.HealthCheckRequest(), timeout=5)
            return refused, reply.status
        finally:
            await server.stop(0)

    refused, status = asyncio.run(scenario())
    assert refused == grpc.StatusCode.UNAVAILABLE  # handshake fails without a client certificate
    assert status == health_pb2.HealthCheckResponse.SERVING


def test_tls_files_are_checked(tmp_path: Path) -> None:
    from service.security import TlsConfigError, grpc_server_credentials, uvicorn_ssl_options

    with pytest.raises(TlsConfigError, match="tls_cert_file"):
        grpc_server_credentials(str(tmp_path / "nope.pem"), str(tmp_path / "nope.key"))
    with pytest.raises(TlsConfigError, match="together"):
        uvicorn_ssl_options(str(tmp_path / "a.pem"), None)
    assert uvicorn_ssl_options(None, None) == {}


def test_grpc_client_speaks_tls_and_sends_the_key(secure_server, tls_files, https) -> None:  # noqa: ANN001, ARG001
    from e3grasp_client import GraspGrpcClient, ServerError

    rgb, depth, k = soak.load_frame()
    target, ca = f"localhost:{secure_server.grpc_port}", tls_files[0].read_bytes()
    with GraspGrpcClient(target, root_certificates=ca, api_key=API_KEY, retry=soak.NO_RETRY) as client:
        assert client.is_ready()
        assert client.model_info()["model_id"].endswith("+onnx")
        assert client.detect(rgb, depth, k).model_id.endswith("+onnx")
        results = list(client.stream([{"rgb": rgb, "depth": depth, "intrinsics": k}]))
        assert len(results) == 1 and results[0].error is None
    with GraspGrpcClient(target, root_certificates=ca, retry=soak.NO_RETRY) as keyless:
        with pytest.raises(ServerError, match="UNAUTHENTICATED"):
            keyless.detect(rgb, depth, k)


def _png_header_only(width: int, height: int, bit_depth: int, colour_type: int) -> bytes:
    """A PNG signature + IHDR claiming width x height, with no pixel data: a decompression bomb's header."""
    import struct
    import zlib

    chunk = b"IHDR" + struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


def test_decompression_bomb_refused_on_both_transports(secure_server, tls_files, https) -> None:  # noqa: ANN001, ARG001
    from e3grasp_client import GraspClient, GraspGrpcClient, PayloadTooLarge

    rgb = _png_header_only(30000, 30000, 8, 2)  # 900 Mpx claimed in 33 bytes
    depth = _png_header_only(30000, 30000, 16, 0)
    k = {"fx": 500.0, "fy": 500.0, "cx": 15000.0, "cy": 15000.0}
    target, ca = f"localhost:{secure_server.grpc_port}", tls_files[0].read_bytes()
    with GraspGrpcClient(target, root_certificates=ca, api_key=API_KEY, retry=soak.NO_RETRY) as client:
        with pytest.raises(PayloadTooLarge, match="exceeds the limit"):
            client.detect(rgb, depth, k)
    os.environ["SSL_CERT_FILE"] = str(tls_files[0])  # httpx trusts the test CA through the environment
    try:
        url = f"https://localhost:{secure_server.http_port}"
        with GraspClient(url, headers={"X-API-Key": API_KEY}, retry=soak.NO_RETRY, transport="multipart") as rest:
            with pytest.raises(PayloadTooLarge, match="exceeds the limit"):
                rest.detect(rgb, depth, k)
    finally:
        del os.environ["SSL_CERT_FILE"]
    assert https.get("/readyz").status_code == 200
