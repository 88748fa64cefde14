"""The ``e3grasp`` command line: one entry point, one module per subcommand (imported lazily).

Subcommands register here by name -> "module:function"; each function takes the argv tail and returns
an exit code. Lazy imports keep ``e3grasp --help`` fast and keep ``serve`` free of training code.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "detect": ("model.cli_detect:main", "detect grasps in one RGB-D frame"),
    "bench": ("benchmarks.cli:main", "benchmarks that print JSON (model, serve, real)"),
    "serve": ("service.__main__:main", "run the REST + gRPC grasp service"),
    "synth": ("training.synth.cli:main", "generate a synthetic dataset (GraspNet layout)"),
    "train": ("training.train:main", "train E3GNet"),
    "eval": ("training.evaluate:main", "GraspNet-style AP evaluation"),
    "export": ("training.export:main", "export weights (safetensors / ONNX)"),
    "soup": ("training.soup:main", "average weights files of one run (model soup)"),
}


def _usage() -> str:
    lines = ["usage: e3grasp <command> [options]", "", "commands:"]
    lines += [f"  {name:<8} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``e3grasp <command> ...`` to the command's module."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name in ("-V", "--version"):
        from e3grasp import __version__

        print(__version__)
        return 0
    if name not in COMMANDS:
        print(f"e3grasp: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    module_name, func_name = target.split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    return int(func(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
