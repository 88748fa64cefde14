"""Import a script of the repository (not a package: ``scripts/``, ``protos/``) by its path, for tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType


def load_script(path: Path, name: str) -> ModuleType:
    """The module of the Python file ``path``, registered as ``name`` in ``sys.modules``.

    Registered before it runs, because dataclasses (and pickling) resolve a class's module there.
    """
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None, f"cannot load {path}"
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
