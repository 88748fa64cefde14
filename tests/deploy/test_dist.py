"""Release artifacts: what `make dist` builds installs and works outside the repository.

- ``make dist`` writes four files: the wheel and sdist of ``e3grasp`` (weights, model card and sample
  frames inside) and of ``e3grasp-client``.
- The server wheel goes into a clean venv from the runtime lock (``requirements/serve.txt``), runs
  ``e3grasp detect`` on the sample frame it carries, then ``e3grasp serve`` with the weights it carries.
- The client wheel goes into a second clean venv, without torch, and talks to that server over REST
  and gRPC through its CLI and its Python API.

Every command runs with a temporary directory as cwd and no PYTHONPATH, so nothing is imported from
the tree. Marked slow (about 1.5 min on 2 busy cores, most of it unpacking torch); `make test` runs it.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import sysconfig
import tarfile
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

import e3grasp

REPO = Path(__file__).resolve().parents[2]
VERSION = e3grasp.__version__
SAMPLE = REPO / "samples" / "scene_0000"
WEIGHTS = REPO / "model" / "weights" / "e3gnet-s0.safetensors"
MODEL_ID = f"e3gnet-s0@{hashlib.sha256(WEIGHTS.read_bytes()).hexdigest()[:12]}"
# The server wheel carries the compiled post-processing loops (model/native/kernels.c): a platform wheel.
PLATFORM_TAG = "cp{0}{1}-cp{0}{1}-{2}".format(
    *sys.version_info[:2], sysconfig.get_platform().replace("-", "_").replace(".", "_")
)
ARTIFACTS = {
    "server_wheel": f"e3grasp-{VERSION}-{PLATFORM_TAG}.whl",
    "server_sdist": f"e3grasp-{VERSION}.tar.gz",
    "client_wheel": f"e3grasp_client-{VERSION}-py3-none-any.whl",
    "client_sdist": f"e3grasp_client-{VERSION}.tar.gz",
}
SHIPPED = [  # inside the server wheel (the sdist has them under e3grasp-VERSION/)
    "model/weights/e3gnet-s0.safetensors",
    "model/weights/model_card.json",
    "model/weights/MODEL_CARD.md",
    "e3grasp/samples/scene_0000/rgb.png",
    "e3grasp/samples/scene_0000/depth.png",
    "e3grasp/samples/scene_0000/intrinsics.json",
]
START_TIMEOUT_S = 240  # torch import + warm-up while other jobs share the 2 cores

pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}


def _run(cmd: list[str], cwd: Path, timeout_s: float = 600) -> str:
    done = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, f"{' '.join(cmd)} exited {done.returncode}:\n{(done.stdout + done.stderr)[-4000:]}"
    return done.stdout


def _clean_venv(path: Path) -> Path:
    """A venv without pip and without the dev venv's packages; the dev venv's pip installs into it."""
    _run([sys.executable, "-m", "venv", "--without-pip", str(path)], cwd=path.parent)
    return path / "bin" / "python"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pip(python: Path, *args: str) -> str:
    return _run([sys.executable, "-m", "pip", "--python", str(python), *args], cwd=python.parents[2])


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``make dist`` into a temporary folder (the set-up stamp is taken as done: pytest runs inside it)."""
    out = tmp_path_factory.mktemp("dist")
    bin_dir = Path(sys.executable).parent
    _run(["make", "-s", "-o", ".venv/.installed", "dist", f"DIST={out}", f"BIN={bin_dir}"], cwd=REPO)
    assert sorted(p.name for p in out.iterdir()) == sorted(ARTIFACTS.values())
    return {key: out / name for key, name in ARTIFACTS.items()}


@pytest.fixture(scope="module")
def server_venv(dist: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Clean venv: the runtime lock, then both wheels without resolving anything else; ``pip check``.

    Left to pytest's tmp-dir retention (it keeps the last 3 runs): deleting its 1.6 GB here took 30 s
    on the shared development disk.
    """
    python = _clean_venv(tmp_path_factory.mktemp("server") / "venv")
    # --no-compile: byte-compiling all of torch at install costs ~3x the CPU time of the install itself;
    # the few modules the commands below import are compiled on first use instead.
    _pip(python, "install", "-q", "--no-compile", "-r", str(REPO / "requirements" / "serve.txt"))
    _pip(python, "install", "-q", "--no-deps", "--no-index", str(dist["server_wheel"]), str(dist["client_wheel"]))
    _pip(python, "check")  # the lock satisfies every Requires-Dist of both wheels
    return python


@pytest.fixture(scope="module")
def client_venv(dist: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Clean venv with only the client wheel and its dependencies (at the locked versions)."""
    python = _clean_venv(tmp_path_factory.mktemp("client") / "venv")
    lock = str(REPO / "requirements" / "dev.txt")
    _pip(python, "install", "-q", "--no-compile", str(dist["client_wheel"]), "-c", lock)
    return python


@pytest.fixture(scope="module")
def wheel_server(server_venv: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """``e3grasp serve`` from the server venv with the weights its wheel carries, on free loopback ports."""
    workdir = tmp_path_factory.mktemp("serve")
    http_port, grpc_port = _free_port(), _free_port()
    cmd = [str(server_venv.parent / "e3grasp"), "serve", "--host", "127.0.0.1", "--http-port", str(http_port)]
    cmd += ["--grpc-port", str(grpc_port), "--max-batch-size", "1", "--num-threads", "1", "--drain-timeout-s", "2"]
    log = (workdir / "serve.log").open("w+")
    proc = subprocess.Popen(cmd, cwd=workdir, env=_env(), stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{http_port}"
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"e3grasp serve (wheel) exited with {proc.returncode}:\n{log.read()[-4000:]}")
            try:
                if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"e3grasp serve (wheel) not ready after {START_TIMEOUT_S} s")
            time.sleep(0.3)
        yield url, f"127.0.0.1:{grpc_port}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def test_dist_carries_weights_model_card_and_samples(dist: dict[str, Path]) -> None:
    with zipfile.ZipFile(dist["server_wheel"]) as wheel:
        names = set(wheel.namelist())
        assert set(SHIPPED) <= names, sorted(set(SHIPPED) - names)
        assert [n for n in names if n.startswith("model/native/_kernels") and n.endswith(".so")], "no compiled kernels"
        assert wheel.read("model/weights/e3gnet-s0.safetensors") == WEIGHTS.read_bytes()
        metadata = wheel.read(f"e3grasp-{VERSION}.dist-info/METADATA").decode()
    assert f"\nVersion: {VERSION}\n" in metadata and "\nRequires-Dist: scipy>=1.10\n" in metadata
    with tarfile.open(dist["server_sdist"]) as sdist:
        members = set(sdist.getnames())
    assert {f"e3grasp-{VERSION}/{name}" for name in SHIPPED} <= members
    assert f"e3grasp-{VERSION}/pyproject.toml" in members
    assert f"e3grasp-{VERSION}/model/native/kernels.c" in members
    with zipfile.ZipFile(dist["client_wheel"]) as wheel:
        names = set(wheel.namelist())
        metadata = wheel.read(f"e3grasp_client-{VERSION}.dist-info/METADATA").decode()
    typed = {"e3grasp_client/py.typed", "e3grasp_client/_proto/grasp_pb2.py", "e3grasp_client/_proto/grasp_pb2.pyi"}
    assert typed <= names
    assert not [n for n in names if n.split("/")[0] in ("model", "service", "e3grasp", "training")]
    requires = {line.split(": ", 1)[1] for line in metadata.splitlines() if line.startswith("Requires-Dist: ")}
    assert not [r for r in requires if r.startswith("torch")] and any(r.startswith("grpcio>=") for r in requires)
    with tarfile.open(dist["client_sdist"]) as sdist:
        assert f"e3grasp_client-{VERSION}/e3grasp_client/_proto/grasp_pb2_grpc.py" in sdist.getnames()


def test_server_wheel_detects_on_its_bundled_sample(server_venv: Path, tmp_path: Path) -> None:
    where = _run(
        [str(server_venv), "-c", "import e3grasp, model; print(e3grasp.__file__); print(model.__file__)"], cwd=tmp_path
    ).split()
    site = server_venv.parents[1]
    assert all(Path(p).is_relative_to(site) for p in where), where  # the installed wheel, not the tree
    sample = Path(where[0]).parent / "samples" / "scene_0000"
    out = tmp_path / "grasps.json"
    cmd = [str(server_venv.parent / "e3grasp"), "detect", "--rgb", str(sample / "rgb.png")]
    cmd += ["--depth", str(sample / "depth.png"), "--intrinsics", str(sample / "intrinsics.json")]
    # fp32: the same answer on every host, and no onnxruntime export (tests/model/test_precision.py tests auto).
    cmd += ["--top-k", "5", "--precision", "fp32", "--output", str(out)]
    _run(cmd, cwd=tmp_path)
    result = json.loads(out.read_text())
    assert result["model_id"] == MODEL_ID  # the weights the wheel carries, not a random init
    assert 1 <= len(result["grasps"]) <= 5
    positions = np.array([g["position"] for g in result["grasps"]])
    assert np.isfinite(positions).all() and (positions[:, 2] > 0).all()
    assert _run([str(server_venv.parent / "e3grasp"), "--version"], cwd=tmp_path).strip() == VERSION


CLIENT_SCRIPT = """
import importlib.util, json, sys
from e3grasp_client import GraspClient, GraspGrpcClient
url, target = sys.argv[1:3]
with GraspClient(url) as rest, GraspGrpcClient(target) as grpc_client:
    print(json.dumps({
        "torch": importlib.util.find_spec("torch") is not None,
        "tree": [m for m in ("model", "service", "e3grasp") if importlib.util.find_spec(m) is not None],
        "ready": [rest.is_ready(), grpc_client.is_ready()],
        "rest_version": rest.model_info()["version"],
        "grpc_version": grpc_client.model_info()["info"]["version"],
    }))
"""


def test_client_wheel_without_torch_against_the_wheel_server(
    client_venv: Path, wheel_server: tuple[str, str], tmp_path: Path
) -> None:
    url, target = wheel_server
    seen = json.loads(_run([str(client_venv), "-c", CLIENT_SCRIPT, url, target], cwd=tmp_path))
    assert seen == {"torch": False, "tree": [], "ready": [True, True], "rest_version": VERSION, "grpc_version": VERSION}
    frame = ["--rgb", str(SAMPLE / "rgb.png"), "--depth", str(SAMPLE / "depth.png")]
    frame += ["--intrinsics", str(SAMPLE / "intrinsics.json"), "--top-k", "5"]
    results = {}
    for transport, where in (("rest", ["--url", url]), ("grpc", ["--grpc", target])):
        out = tmp_path / f"{transport}.json"
        _run([str(client_venv.parent / "e3grasp-client"), "detect", *where, *frame, "--output", str(out)], cwd=tmp_path)
        results[transport] = json.loads(out.read_text())
    for result in results.values():
        assert result["model_id"] == MODEL_ID and 1 <= len(result["grasps"]) <= 5
    best = [np.array(results[t]["grasps"][0]["position"]) for t in ("rest", "grpc")]
    np.testing.assert_allclose(best[0], best[1], atol=1e-4)  # one server, one frame: the same best grasp
