#!/usr/bin/env bash
# The compiled post-processing loops (model/native/kernels.c) under AddressSanitizer + UBSan: builds an
# instrumented copy of the library, then runs every test that exercises it against that copy
# (E3GRASP_NATIVE_LIBRARY), with the sanitizer runtimes preloaded into Python. Any out-of-bounds access,
# use after free or undefined behaviour aborts the run.
#
#   scripts/native_sanitizers.sh [PYTHON]     # default .venv/bin/python
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${1:-.venv/bin/python}
CC=${CC:-gcc}
ASAN=$("$CC" -print-file-name=libasan.so 2>/dev/null || true)
UBSAN=$("$CC" -print-file-name=libubsan.so 2>/dev/null || true)
if [ ! -f "$ASAN" ] || [ ! -f "$UBSAN" ]; then  # -print-file-name echoes the bare name when it has none
    echo "SKIPPED (native sanitizers): $CC has no AddressSanitizer/UBSan runtime (libasan, libubsan)"
    exit 0
fi
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
"$CC" -O1 -g -std=c99 -ffp-contract=off -fPIC -shared -fsanitize=address,undefined -fno-omit-frame-pointer \
    -o "$OUT/kernels_asan.so" model/native/kernels.c -lm
export E3GRASP_NATIVE_LIBRARY="$OUT/kernels_asan.so"
export ASAN_OPTIONS=detect_leaks=0:abort_on_error=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
LD_PRELOAD="$ASAN $UBSAN" \
    "$PYTHON" -m pytest -q -p no:cacheprovider \
    tests/model/test_native.py tests/model/test_postprocess_vectorised.py tests/model/test_sensor_check.py \
    tests/model/test_region_feature_propagation.py tests/model/test_postprocess.py tests/model/test_detector.py \
    tests/model/test_shipped_weights.py tests/model/test_workspace.py
