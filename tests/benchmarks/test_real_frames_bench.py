"""``e3grasp bench real`` on the real sample frames in ../shared (read in place, never copied)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.real_frames import REAL, discover_samples, main

pytestmark = pytest.mark.real_data


def test_every_set_and_frame_is_discovered() -> None:
    manifest = json.loads((REAL / "manifest.json").read_text())["samples"]
    samples = discover_samples(REAL)
    assert [s["id"] for s in samples] == sorted(s["id"] for s in manifest)
    sets = {str(s["id"]).split("/")[0] for s in samples}
    assert {p.name for p in REAL.iterdir() if p.is_dir()} == sets


def test_bench_real_reports_the_model_beside_the_baseline(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "real.json"
    assert main(["--set", "nvlabs_6dof_graspnet", "--top-k", "3", "--output", str(out)]) == 0
    report = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == report
    assert set(report["sets"]) == {"nvlabs_6dof_graspnet"}
    frames = report["frames"]
    methods = {"model", "model+auto", "baseline"}  # the default variants, the reference baseline
    assert len(frames) == 10 and all(set(f["methods"]) == methods for f in frames)
    assert report["options"]["model+auto"]["workspace"] == "auto" and report["options"]["model"]["workspace"] == "none"
    for method in methods:
        total = report["total"][method]
        good = sum(f["methods"][method]["good_of_top_k"] for f in frames)
        assert total["top_k_good"] == good and total["top_k_share"] == pytest.approx(good / 30, abs=1e-4)
        assert total["top1_good"] == sum(f["methods"][method]["top1_good"] for f in frames)
        assert sum(total["verdicts"].values()) == 30  # every judged slot is a verdict or missing
