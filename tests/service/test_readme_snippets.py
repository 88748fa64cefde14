"""The Python snippets in README.md and clients/python/README.md run as written against the real server."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, Served

READMES = [REPO / "README.md", REPO / "clients" / "python" / "README.md"]


def snippets(readme: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", readme.read_text(), flags=re.DOTALL)


@pytest.mark.parametrize("readme", READMES, ids=["top", "client"])
def test_readme_snippets_run_against_the_server(server: Served, readme: Path):
    blocks = snippets(readme)
    assert len(blocks) == 2  # robot controller, camera stream
    env = {**os.environ, "E3GRASP_URL": server.url, "E3GRASP_GRPC": server.target}
    outputs = []
    for code in blocks:
        done = subprocess.run(
            [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 0, done.stderr[-2000:]
        outputs.append([json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")])
    (robot,), stream = outputs
    assert robot["model"] == "random-init-s0-seed0" and len(robot["position_m"]) == 3
    assert len(stream) >= 1 and stream[-1]["id"] == "frame-4"  # the newest frame is always answered
