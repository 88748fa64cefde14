"""The dependency lock (requirements/*.txt, compiled by `make lock`) and the one release number.

The lock is what a fresh machine installs (`make setup`, the server wheel's clean venv, the Docker
images). These checks are static: they read the lock, the two pyproject.toml files, the changelog and
the shipped weights, and fail when someone changes one without the others.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import e3grasp_client
import pytest
import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

import e3grasp

REPO = Path(__file__).resolve().parents[2]
DEV_LOCK = REPO / "requirements" / "dev.txt"
SERVE_LOCK = REPO / "requirements" / "serve.txt"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)$")
OWN = {"e3grasp", "e3grasp-client"}


def read_lock(path: Path) -> dict[str, str]:
    """``{canonical name: version}`` of a pip-compile output; fails on any line that is not ``name==version``."""
    pins: dict[str, str] = {}
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        match = PIN.match(line)
        assert match, f"{path.name}:{number}: {raw!r} is not an exact pin (name==version)"
        pins[canonicalize_name(match.group(1))] = match.group(2)
    return pins


def project_requirements(pyproject: Path, extras: tuple[str, ...] = ()) -> list[Requirement]:
    """Main dependencies plus the named extras of a pyproject.toml (self-references like ``e3grasp[train]``
    expanded)."""
    project = tomllib.loads(pyproject.read_text())["project"]
    optional = project.get("optional-dependencies", {})
    out, todo, seen = [], list(extras), set()
    out += [Requirement(r) for r in project["dependencies"]]
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for req in map(Requirement, optional[extra]):
            if canonicalize_name(req.name) == canonicalize_name(project["name"]):
                todo += sorted(req.extras)
            else:
                out.append(req)
    return out


@pytest.mark.parametrize("lock", [DEV_LOCK, SERVE_LOCK], ids=lambda p: p.name)
def test_lock_pins_everything_and_names_no_index(lock: Path) -> None:
    pins = read_lock(lock)  # every line name==version
    assert pins["torch"] == "2.13.0+cpu"  # the CPU build pip resolves from local disk, never the CUDA one
    assert not OWN & set(pins), "our own packages come from the tree or the wheels, not from an index"
    text = lock.read_text()
    assert "://" not in text and not re.search(r"^\s*-", text, flags=re.MULTILINE), "indexes are machine settings"


def test_serve_lock_is_the_dev_lock_restricted() -> None:
    dev, serve = read_lock(DEV_LOCK), read_lock(SERVE_LOCK)
    assert {name: dev.get(name) for name in serve} == serve
    assert "pytest" not in serve and "grpcio-tools" not in serve  # runtime only


@pytest.mark.parametrize(
    ("lock", "sources"),
    [
        (DEV_LOCK, [(REPO / "pyproject.toml", ("dev", "train", "onnx")), (REPO / "clients/python/pyproject.toml", ())]),
        (SERVE_LOCK, [(REPO / "pyproject.toml", ("onnx",)), (REPO / "clients/python/pyproject.toml", ())]),
    ],
    ids=["dev.txt", "serve.txt"],
)  # fmt: skip
def test_lock_satisfies_every_declared_dependency(lock: Path, sources: list[tuple[Path, tuple[str, ...]]]) -> None:
    pins = read_lock(lock)
    for pyproject, extras in sources:
        for req in project_requirements(pyproject, extras):
            name = canonicalize_name(req.name)
            if name in OWN:
                continue
            assert name in pins, f"{req} ({pyproject.relative_to(REPO)}) is not in {lock.name}: run `make lock`"
            assert req.specifier.contains(pins[name], prereleases=True), (
                f"{lock.name} pins {name}=={pins[name]}, outside {req} ({pyproject.relative_to(REPO)}): run `make lock`"
            )


def test_scipy_is_a_runtime_dependency() -> None:
    main = {canonicalize_name(r.name): r for r in project_requirements(REPO / "pyproject.toml")}
    assert "scipy" in main and main["scipy"].specifier.contains("1.10")
    assert Version(read_lock(SERVE_LOCK)["scipy"]) >= Version("1.10")


def _changelog_releases() -> list[str]:
    """Version headings of CHANGELOG.md, newest first (``## [0.1.0] - 2026-12-15``; Unreleased skipped)."""
    text = (REPO / "CHANGELOG.md").read_text()
    return re.findall(r"^## \[(\d+\.\d+\.\d+[^\]]*)\] - \d{4}-\d{2}-\d{2}$", text, flags=re.MULTILINE)


def test_one_release_number() -> None:
    server = tomllib.loads((REPO / "pyproject.toml").read_text())
    client = tomllib.loads((REPO / "clients/python/pyproject.toml").read_text())
    # Both pyproject.toml files read the number from the package; neither spells it.
    assert "version" not in server["project"] and "version" in server["project"]["dynamic"]
    assert server["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "e3grasp.__version__"}
    assert client["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "e3grasp_client.__version__"}
    assert e3grasp_client.__version__ == e3grasp.__version__, "server and client are released together"
    releases = _changelog_releases()
    assert releases and releases[0] == e3grasp.__version__, f"newest CHANGELOG.md release {releases[:1]}"


def test_changelog_names_the_shipped_weights() -> None:
    weights = REPO / "model" / "weights" / "e3gnet-s0.safetensors"
    model_id = f"e3gnet-s0@{hashlib.sha256(weights.read_bytes()).hexdigest()[:12]}"  # as Detector names it
    assert model_id in (REPO / "CHANGELOG.md").read_text(), f"CHANGELOG.md does not say which release ships {model_id}"


@pytest.mark.parametrize("dockerfile", ["Dockerfile", "Dockerfile.cuda"])
def test_images_install_from_the_runtime_lock(dockerfile: str) -> None:
    text = (REPO / "docker" / dockerfile).read_text().replace("\\\n", " ")
    assert "COPY requirements/serve.txt requirements/serve.txt" in text
    assert "!requirements/serve.txt" in (REPO / "docker" / f"{dockerfile}.dockerignore").read_text().splitlines()
    installs = re.findall(r"pip install [^;&\n]*", text)
    assert installs and any("-r /tmp/locked.txt" in cmd for cmd in installs)
    for cmd in installs:  # each one either installs the lock, is constrained by it, or resolves nothing
        assert "-r /tmp/locked.txt" in cmd or "-c /tmp/locked.txt" in cmd or "--no-deps" in cmd, cmd
