"""Generate the Python gRPC code from ``protos/e3grasp/v1/grasp.proto`` into the client package.

Usage: ``python protos/generate.py [--out DIR]`` (default: ``clients/python/e3grasp_client/_proto``).

protoc writes absolute imports from the proto's path under ``-I`` (``from e3grasp.v1 import
grasp_pb2``), which would resolve to our ``e3grasp`` CLI package. So we generate into a scratch
directory and rewrite those imports to package-relative ones (``from . import grasp_pb2``); the
output is committed and ``tests/clients/test_proto_fresh.py`` fails when it is stale.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output package directory")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        sys.stdout.write(f"{path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
