#!/usr/bin/env bash
# A 10-minute E3GNet-S0 run on one CUDA GPU (or NGPUS GPUs with torchrun DDP), then export.
#
#   training/recipes/gpu_10min.sh DATA_DIR [RUN_DIR]
#   NGPUS=4 training/recipes/gpu_10min.sh data/synth runs/gpu
#
# Why these numbers: on a GPU the network is cheap and the bottleneck is the DataLoader (PNG decode,
# resize, augmentation and target building run on the CPU, ~0.1-0.2 s per view per core), so we use
# every core for workers and a larger input (640x360, the shipped default size) instead of 320x180.
# bf16 autocast halves activation memory; the schedule (--steps) is sized for ~9 minutes at an
# assumed ~60 views/s and --max-minutes stops the run safely if the machine is slower.
# Status: the CUDA/DDP code paths are exercised on CPU (gloo) in tests/training/test_train.py;
# this script itself has not been run on a GPU yet.
set -euo pipefail

DATA=${1:?usage: gpu_10min.sh DATA_DIR [RUN_DIR]}
RUN=${2:-runs/gpu-s0-$(date -u +%Y%m%d-%H%M)}
NGPUS=${NGPUS:-1}
CORES=$(nproc)
WORKERS=${WORKERS:-$(( CORES / NGPUS > 2 ? CORES / NGPUS - 1 : 1 ))}
BATCH=${BATCH:-32}
STEPS=${STEPS:-$(( 32000 / (BATCH * NGPUS) ))}

ARGS=(--data "$DATA" --out "$RUN" --variant s0 --size 640x360 --batch "$BATCH" --steps "$STEPS"
      --lr 3e-3 --warmup 100 --workers "$WORKERS" --device cuda --amp --max-minutes 9
      --ckpt-minutes 2 --log-every 20)

export OMP_NUM_THREADS=1  # workers are processes; keep each single-threaded
if [ "$NGPUS" -gt 1 ]; then
  python -m torch.distributed.run --standalone --nproc-per-node "$NGPUS" -m training.train "${ARGS[@]}"
else
  python -m training.train "${ARGS[@]}"
fi
python -m training.export --run "$RUN" --out "$RUN/weights" --note "gpu_10min recipe on $DATA"
tail -n 3 "$RUN/metrics.jsonl"
