#!/bin/bash
# Training ablations of the synthetic world (issue 12, item 6): which parts of generator v2 move the
# held-out synthetic AP and the real dev frames.
#
# One factor is removed per dataset (textures, environment structure, sensor noise); every run fine-tunes
# the same init for the same number of steps (steps, not minutes, so other load on the machine cannot bias
# a run), and the full world is trained twice (seeds 0 and 1) to show the protocol's own noise.
# Resumable: finished datasets, runs and evaluations are skipped. Prints a markdown table at the end.
#
#   scripts/ablate_world.sh INIT_WEIGHTS [OUT_DIR] [STEPS]
#
# The model card's table: INIT = the v1 weights e3gnet-s0@c21f38df96f0, OUT_DIR runs/ablate, STEPS 800
# (about 6 min per run on one core of the development CPU).
set -euo pipefail
INIT=${1:?usage: scripts/ablate_world.sh INIT_WEIGHTS [OUT_DIR] [STEPS]}
OUT=${2:-runs/ablate}
STEPS=${3:-800}
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
declare -A DATA_FLAGS=([full]="" [notex]="--no-textures" [nostruct]="--mix none" [nonoise]="--no-noise")
# run name -> dataset and training seed
declare -A RUN_DATA=([full]=full [fullseed1]=full [notex]=notex [nostruct]=nostruct [nonoise]=nonoise)
declare -A RUN_SEED=([full]=0 [fullseed1]=1 [notex]=0 [nostruct]=0 [nonoise]=0)
RUNS=(full fullseed1 notex nostruct nonoise)

for data in full notex nostruct nonoise; do
  [ -f "$OUT/data_$data/.done" ] && continue
  # shellcheck disable=SC2086  # the flags are words
  e3grasp synth --world cell --split train --scenes 160 --views 8 --size 320x180 --objects-per-scene 2-10 \
    --seed 7 --workers 1 --no-progress --out "$OUT/data_$data" ${DATA_FLAGS[$data]} >> "$OUT/synth_$data.log" 2>&1
  touch "$OUT/data_$data/.done"
done

for run in "${RUNS[@]}"; do
  dir="$OUT/run_$run"
  if [ ! -f "$dir/.done" ]; then
    resume=()
    [ -f "$dir/checkpoint.safetensors" ] && resume=(--resume)
    e3grasp train --data "$OUT/data_${RUN_DATA[$run]}" --out "$dir" --init "$INIT" --size 320x180 --batch 8 \
      --lr 1e-3 --warmup 50 --steps "$STEPS" --threads 1 --workers 0 --ckpt-minutes 3 --seed "${RUN_SEED[$run]}" \
      --no-progress "${resume[@]}" >> "$OUT/train_$run.log" 2>&1
    touch "$dir/.done"
  fi
  [ -f "$OUT/export_$run/e3gnet-s0.safetensors" ] || e3grasp export --run "$dir" --out "$OUT/export_$run" > /dev/null
done

evaluate() {  # name weights
  [ -f "$OUT/eval_novel_$1.json" ] || e3grasp eval --data data/synth2 --split novel --views 4 --json --quiet \
    --weights "$2" > "$OUT/eval_novel_$1.json"
  [ -f "$OUT/real_$1.json" ] || e3grasp bench real --weights "$2" --variants model,model+auto --no-baseline \
    --output "$OUT/real_$1.json" > /dev/null
}
evaluate init "$INIT"
for run in "${RUNS[@]}"; do evaluate "$run" "$OUT/export_$run/e3gnet-s0.safetensors"; done

python - "$OUT" "${RUNS[@]}" <<'PY'
import json
import sys

out, runs = sys.argv[1], sys.argv[2:]
print("| run | novel AP | gqcnn auto: top-1, top-10 | NVlabs auto | gqcnn none | NVlabs none |")
print("|---|---|---|---|---|---|")
for name in ["init", *runs]:
    ap = json.load(open(f"{out}/eval_novel_{name}.json"))["AP"]
    sets = json.load(open(f"{out}/real_{name}.json"))["sets"]
    cell = lambda s, m: f"{sets[s][m]['top1_good']}, {100 * sets[s][m]['top_k_share']:.0f} %"  # noqa: E731
    gq, nv = "gqcnn_single_object", "nvlabs_6dof_graspnet"
    row = [cell(gq, "model+auto"), cell(nv, "model+auto"), cell(gq, "model"), cell(nv, "model")]
    print(f"| {name} | {ap:.1f} | " + " | ".join(row) + " |")
PY
