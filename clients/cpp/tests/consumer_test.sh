#!/bin/sh
# Install the client into a prefix outside the repo, build the README's controller snippet against it
# with find_package(e3grasp_client) and with pkg-config, and run both against the test server.
#   consumer_test.sh BUILD_DIR README.md CONSUMER_DIR STATE_DIR
set -eu
build=$1 readme=$2 consumer=$3 state=$4
work=$(mktemp -d /tmp/e3grasp-consumer.XXXXXX)
trap 'rm -rf "$work"' EXIT
cmake --install "$build" --prefix "$work/prefix" > "$work/install.log"

mkdir -p "$work/project"
cp "$consumer/CMakeLists.txt" "$work/project/"
# The first ```cpp block of the README is the controller snippet.
awk '/^```cpp$/ {on=1; next} /^```$/ && on {exit} on {print}' "$readme" > "$work/project/main.cpp"
test -s "$work/project/main.cpp" || { echo "no \`\`\`cpp block in $readme"; exit 1; }
if grep -n -E '#include *[<"](grpc|google/protobuf)' "$work/prefix/include/e3grasp/"*.hpp; then
  echo "installed headers include gRPC / protobuf headers"; exit 1
fi

cmake -S "$work/project" -B "$work/project/build" -DCMAKE_PREFIX_PATH="$work/prefix" > "$work/configure.log"
nice -n 10 cmake --build "$work/project/build" > "$work/build.log" || { cat "$work/build.log"; exit 1; }

export PKG_CONFIG_PATH="$work/prefix/lib/pkgconfig"
libdir=$(pkg-config --variable=libdir e3grasp_client)
# shellcheck disable=SC2046
nice -n 10 g++ -std=c++17 -o "$work/controller_pc" "$work/project/main.cpp" \
  $(pkg-config --cflags --libs e3grasp_client) "-Wl,-rpath,$libdir"

target=$(sed -n 's/^plain_target=//p' "$state/servers.env")
for exe in "$work/project/build/controller" "$work/controller_pc"; do
  out=$(E3GRASP_GRPC="$target" "$exe")
  echo "$(basename "$exe"): $out"
  echo "$out" | grep -q '"score"' || { echo "unexpected output"; exit 1; }
done
# The binaries find the library through the install's RPATH / -rpath, not the build tree.
ldd "$work/project/build/controller" | grep -q "$work/prefix" || { ldd "$work/project/build/controller"; exit 1; }
echo "installed package: find_package and pkg-config builds ok"
