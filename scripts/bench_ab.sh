#!/usr/bin/env bash
# Interleaved A/B of `e3grasp bench model` between an earlier commit and the working tree, for noisy shared
# hosts where one run's timings say little: the two trees alternate, one benchmark process each, ROUNDS
# times, and every run prints one JSON line (tree, commit, p50 stages, total / dense, post share). Quote
# the medians of the rounds, and compare runs of the same round.
#
#   scripts/bench_ab.sh BASE_REV [ROUNDS] [RUNS] [SIZE]     # e.g. scripts/bench_ab.sh 62556df 5 60 320x180
#
# BASE_REV is checked out into a temporary worktree with its own build of the compiled kernels (the same
# flags as pyproject.toml's), removed at exit. Both trees share the working tree's virtual environment and
# a temporary onnxruntime graph cache, so `auto` exports once per tree and then reads its graphs.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${1:?usage: scripts/bench_ab.sh BASE_REV [ROUNDS] [RUNS] [SIZE]}
ROUNDS=${2:-5}
RUNS=${3:-60}
SIZE=${4:-320x180}
PYTHON=${PYTHON:-$PWD/.venv/bin/python}
HERE=$PWD
WORK=$(mktemp -d)
git worktree add --detach --quiet "$WORK/base" "$BASE"
trap 'git -C "$HERE" worktree remove --force "$WORK/base"; rm -rf "$WORK"' EXIT
SUFFIX=$("$PYTHON" -c "import sysconfig; print(sysconfig.get_config_var('EXT_SUFFIX'))")
${CC:-gcc} -O3 -std=c99 -ffp-contract=off -fvisibility=hidden -shared -fPIC "$WORK/base/model/native/kernels.c" \
    -o "$WORK/base/model/native/_kernels$SUFFIX" -lm
export E3GRASP_CACHE_DIR="$WORK/cache"
for _ in $(seq "$ROUNDS"); do
    for tree in base new; do
        if [ "$tree" = base ]; then root="$WORK/base"; else root="$HERE"; fi
        commit=$(git -C "$root" rev-parse --short HEAD)
        # From a neutral folder, so that PYTHONPATH alone decides which tree's packages are imported.
        (cd "$WORK" && PYTHONPATH="$root" "$PYTHON" -m e3grasp.cli bench model --size "$SIZE" --runs "$RUNS" \
            --weights "$HERE/model/weights/e3gnet-s0.safetensors" --json 2>/dev/null) |
            TREE=$tree COMMIT=$commit "$PYTHON" -c '
import json, os, sys
d = json.load(sys.stdin)
keys = ("preprocess", "dense_network", "network", "postprocess", "total")
row = {"tree": os.environ["TREE"], "commit": os.environ["COMMIT"], "model_id": d["model_id"]}
row.update({k: d[f"{k}_ms_p50"] for k in keys})
row.update(total_over_dense=d["total_over_dense"], post_share=d["post_share_of_total"])
print(json.dumps(row))'
    done
done
