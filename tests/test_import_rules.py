"""The dependency direction of docs/architecture.md, enforced by a small AST walk over every module.

service → model ← training, and all three → the client package (the contract's Python face):

* ``service/`` never imports ``training``;
* the client package never imports ``model``, ``service``, ``training`` or ``torch`` (a robot installs it
  without them);
* ``model/`` never imports ``service`` or ``training``.

Every ``import`` and ``from … import`` counts, also the ones inside functions (a lazy import is still a
dependency). Relative imports stay inside their own package and are not checked. ``KNOWN_EXCEPTIONS``
would name a tolerated break of a rule, with its reason; it is empty.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CLIENT = Path("clients/python/e3grasp_client")
RULES: dict[Path, frozenset[str]] = {
    Path("service"): frozenset({"training"}),
    CLIENT: frozenset({"model", "service", "training", "torch"}),
    Path("model"): frozenset({"service", "training"}),
}

# (file, imported package): why it is tolerated for now. None today; a new entry needs a reason here.
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}


def imported_roots(source: str, filename: str = "<string>") -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in ``source``."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def violations(
    root: Path, part: Path, forbidden: frozenset[str], allowed: Mapping[tuple[str, str], str] = KNOWN_EXCEPTIONS
) -> list[str]:
    """``path:line imports name`` for each import of a forbidden package under ``root / part``."""
    out = []
    for path in sorted((root / part).rglob("*.py")):
        relative = path.relative_to(root)
        for line, name in imported_roots(path.read_text(encoding="utf-8"), str(path)):
            if name in forbidden and (relative.as_posix(), name) not in allowed:
                out.append(f"{relative}:{line} imports {name}")
    return out


@pytest.mark.parametrize("part", list(RULES), ids=[str(p) for p in RULES])
def test_part_imports_only_what_the_architecture_allows(part: Path) -> None:
    assert (REPO / part).is_dir()
    assert violations(REPO, part, RULES[part]) == []


def test_a_planted_violation_is_caught(tmp_path: Path) -> None:
    (tmp_path / "model" / "sub").mkdir(parents=True)
    (tmp_path / "model" / "ok.py").write_text("import numpy\nfrom model.types import Grasps\nfrom . import x\n")
    (tmp_path / "model" / "sub" / "bad.py").write_text("def f():\n    from service.core import GraspService\n")
    assert violations(tmp_path, Path("model"), RULES[Path("model")]) == [
        str(Path("model/sub/bad.py")) + ":2 imports service"
    ]
