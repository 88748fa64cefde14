"""Generate the Python gRPC code from ``protos/e3grasp/v1/grasp.proto`` into the client package.

Usage: ``python protos/generate.py [--out DIR]`` (default: ``clients/python/e3grasp_client/_proto``).
``make lock`` runs it right after installing the new lock, so the committed code always comes from
the locked grpcio-tools (``tests/clients/test_client_package.py`` checks both).

protoc writes absolute imports from the proto's path under ``-I`` (``from e3grasp.v1 import
grasp_pb2``), which would resolve to our ``e3grasp`` CLI package. So we generate into a scratch
directory and rewrite those imports to package-relative ones (``from . import grasp_pb2``); the
output is committed and ``tests/clients/test_client_package.py`` fails when it is stale.

The generated modules refuse to import under an older runtime (``GRPC_GENERATED_VERSION`` in
``grasp_pb2_grpc.py``, protobuf's gencode check in ``grasp_pb2.py``). Writing the default package also
sets the client's ``grpcio`` / ``protobuf`` floors in ``clients/python/pyproject.toml`` to exactly those.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
CLIENT_PYPROJECT = ROOT.parent / "clients" / "python" / "pyproject.toml"
PROTO = Path("e3grasp/v1/grasp.proto")
DEFAULT_OUT = ROOT.parent / "clients" / "python" / "e3grasp_client" / "_proto"
GENERATED = ("grasp_pb2.py", "grasp_pb2.pyi", "grasp_pb2_grpc.py")
INIT = '"""Generated protobuf / gRPC code for e3grasp.v1 (do not edit; run protos/generate.py)."""\n'


def _relative_imports(text: str) -> str:
    """Turn ``from e3grasp.v1 import x`` (protoc's absolute form) into ``from . import x``."""
    return re.sub(r"^from e3grasp\.v1 import ", "from . import ", text, flags=re.MULTILINE)


def generate(out_dir: Path) -> list[Path]:
    """Run protoc (grpcio-tools) and write the fixed-up modules into ``out_dir``.

    Args:
        out_dir: target package directory; created if missing, generated files overwritten.

    Returns:
        The written files.

    Raises:
        RuntimeError: protoc failed.
    """
    from grpc_tools import protoc  # dev dependency only

    well_known = Path(protoc.__file__).resolve().parent / "_proto"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        args = [
            "grpc_tools.protoc",
            f"-I{ROOT}",
            f"-I{well_known}",
            f"--python_out={scratch}",
            f"--pyi_out={scratch}",
            f"--grpc_python_out={scratch}",
            str(ROOT / PROTO),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"protoc failed for {PROTO}")
        written = []
        for name in GENERATED:
            src = Path(scratch) / PROTO.parent / name
            dst = out_dir / name
            dst.write_text(_relative_imports(src.read_text()))
            written.append(dst)
    init = out_dir / "__init__.py"
    init.write_text(INIT)
    written.append(init)
    return written


def generated_runtime_floors(package_dir: Path) -> dict[str, str]:
    """The oldest ``grpcio`` and ``protobuf`` that the generated modules in ``package_dir`` import under.

    Args:
        package_dir: a directory written by :func:`generate`.

    Returns:
        ``{"grpcio": "1.85.4", "protobuf": "7.35.1"}``-style versions: ``GRPC_GENERATED_VERSION`` (the
        grpcio-tools release that wrote the code) and the gencode version protobuf validates at import.

    Raises:
        ValueError: a version marker is missing (protoc's output format changed).
    """
    grpc_text = (package_dir / "grasp_pb2_grpc.py").read_text()
    pb_text = (package_dir / "grasp_pb2.py").read_text()
    grpc_match = re.search(r"^GRPC_GENERATED_VERSION = '([0-9.]+)'$", grpc_text, flags=re.MULTILINE)
    pb_match = re.search(
        r"ValidateProtobufRuntimeVersion\(\s*_runtime_version\.Domain\.PUBLIC,\s*(\d+),\s*(\d+),\s*(\d+),", pb_text
    )
    if grpc_match is None or pb_match is None:
        raise ValueError(f"{package_dir}: no GRPC_GENERATED_VERSION or protobuf gencode version found")
    return {"grpcio": grpc_match.group(1), "protobuf": ".".join(pb_match.groups())}


def set_client_floors(pyproject: Path, floors: dict[str, str]) -> None:
    """Rewrite the ``"grpcio>=..."`` / ``"protobuf>=..."`` requirements in the client's pyproject.toml.

    Raises:
        ValueError: a requirement to rewrite is not there.
    """
    text = pyproject.read_text()
    for name, version in floors.items():
        text, count = re.subn(rf'"{name}>=[0-9.]+"', f'"{name}>={version}"', text)
        if count != 1:
            raise ValueError(f'{pyproject}: expected one "{name}>=..." requirement, found {count}')
    pyproject.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output package directory")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        sys.stdout.write(f"{path}\n")
    if args.out.resolve() == DEFAULT_OUT.resolve():
        set_client_floors(CLIENT_PYPROJECT, generated_runtime_floors(args.out))
        sys.stdout.write(f"{CLIENT_PYPROJECT}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
