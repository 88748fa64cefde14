"""Summarise a synth run's log as JSON: scenes done/failed and per-stage seconds (median, p90, mean).

``python -m training.synth.bench data/synth_train.log [more.log ...]``. Each finished scene logs
``scene_XXXX done {'settle': s, 'render': s, ...}`` with its stage timings (one worker's wall time).
"""

from __future__ import annotations

import ast
import json
import re
import sys
from datetime import datetime

import numpy as np

_DONE = re.compile(r"^(\S+ \S+) INFO (scene_\d{4}) done (\{.*\})$")
_FAILED = re.compile(r" ERROR (scene_\d{4}) failed")


def summarise(lines: list[str]) -> dict:
    """Per-stage statistics and throughput of the ``done`` lines of a log."""
    stages: dict[str, list[float]] = {}
    stamps = []
    failed = 0
    for line in lines:
        if m := _DONE.match(line.strip()):
            stamps.append(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f"))
            for k, v in ast.literal_eval(m.group(3)).items():
                stages.setdefault(k, []).append(float(v))
        elif _FAILED.search(line):
            failed += 1
    out: dict = {"scenes_done": len(stamps), "scenes_failed": failed}
    totals = np.sum([np.asarray(v) for v in stages.values()], axis=0) if stages else np.zeros(0)
    stages["total"] = list(totals)
    out["stage_seconds"] = {
        k: {
            "median": round(float(np.median(v)), 2),
            "p90": round(float(np.percentile(v, 90)), 2),
            "mean": round(float(np.mean(v)), 2),
        }
        for k, v in stages.items()
        if len(v)
    }
    if len(stamps) > 1:
        span = (max(stamps) - min(stamps)).total_seconds()
        out["throughput_seconds_per_scene"] = round(span / (len(stamps) - 1), 2)
    return out


def main(argv: list[str] | None = None) -> int:
    paths = sys.argv[1:] if argv is None else argv
    lines = [line for p in paths for line in open(p, encoding="utf-8")]
    print(json.dumps(summarise(lines), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
