#!/usr/bin/env bash
# Issue 13's GPU table in one device call (see scripts/gpu_check.py), from the repository root:
#
#   device run: bash scripts/gpu_check.sh           (timeout_s ~420; the JSON comes back in $OUT)
#
# The device machine has its own Python (3.12, torch with CUDA, numpy, OpenCV, safetensors, grpcio,
# protobuf, httpx) and no network: nothing is installed. The compiled CPU loops are built there for its
# Python first (gcc, the flags of pyproject.toml); without a compiler the numpy twins run instead.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/gpu-check-out}
PYTHON=${PYTHON:-python3}
SUFFIX=$("$PYTHON" -c "import sysconfig; print(sysconfig.get_config_var('EXT_SUFFIX'))")
${CC:-gcc} -O3 -std=c99 -ffp-contract=off -fvisibility=hidden -shared -fPIC model/native/kernels.c \
    -o "model/native/_kernels$SUFFIX" -lm || echo "gpu_check: kernels not built; the numpy twins run" >&2
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
PYTHONUNBUFFERED=1 PYTHONPATH="$PWD:$PWD/clients/python" E3GRASP_CACHE_DIR="$OUT/cache" \
    timeout "${GPU_CHECK_TIMEOUT_S:-400}" "$PYTHON" scripts/gpu_check.py --out "$OUT" --runs "${GPU_CHECK_RUNS:-50}"
status=$?
rm -rf "$OUT/cache"
exit $status
