"""``e3grasp bench <name>``: benchmarks that print one JSON object each."""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "model": "benchmarks.bench_model:main",
    "serve": "benchmarks.bench_service:main",
    "real": "benchmarks.real_frames:main",
}


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in BENCHMARKS:
        print(f"usage: e3grasp bench {{{','.join(BENCHMARKS)}}} [options]", file=sys.stderr)
        return 2
    module, func = BENCHMARKS[args[0]].split(":")
    return int(getattr(importlib.import_module(module), func)(args[1:]) or 0)
