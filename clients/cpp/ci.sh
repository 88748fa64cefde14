#!/bin/sh
# `make cpp` / `make test-cpp`: toolchain (apt when missing), configure + build, then ctest.
#   sh clients/cpp/ci.sh build|test PYTHON
# Prints a SKIPPED line and succeeds only where the toolchain is missing and apt cannot install it.
set -u
action=$1 python=$2
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
build="$here/build"

sh "$repo/scripts/install_cpp_toolchain.sh"
rc=$?
if [ $rc -eq 77 ]; then
  echo "make $([ "$action" = test ] && echo test-cpp || echo cpp): SKIPPED: the C++ toolchain is missing and apt is unavailable"
  exit 0
fi
[ $rc -eq 0 ] || exit $rc
set -e
cmake -S "$here" -B "$build" -DCMAKE_BUILD_TYPE=Release -DE3GRASP_PYTHON="$python" >"$here/build.configure.log" 2>&1 ||
  { cat "$here/build.configure.log"; exit 1; }
nice -n 10 cmake --build "$build" -j2
if [ "$action" = test ]; then
  cd "$build"
  ctest --output-on-failure --timeout 240
fi
