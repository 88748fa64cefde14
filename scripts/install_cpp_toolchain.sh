#!/bin/sh
# The C++ client's build dependencies (clients/cpp), from Debian's packages via apt when missing.
#
# Exit codes: 0 = everything is there (already, or installed now); 77 = something is missing and apt
# cannot be used here (the caller skips, saying so); anything else = the install failed.
# Idempotent and quick when nothing is missing (no apt call at all).
set -u
PACKAGES="cmake g++ make pkg-config libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc libpng-dev openssl"

missing() {
  for tool in cmake g++ make pkg-config protoc grpc_cpp_plugin openssl; do
    command -v "$tool" >/dev/null 2>&1 || { echo "$tool"; return 0; }
  done
  for header in /usr/include/grpcpp/grpcpp.h /usr/include/google/protobuf/message.h /usr/include/png.h; do
    [ -f "$header" ] || { echo "$header"; return 0; }
  done
  return 1
}

what=$(missing) || exit 0
echo "install_cpp_toolchain: $what is missing; installing: $PACKAGES"
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install_cpp_toolchain: apt-get is not available here; install the packages above by hand"
  exit 77
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    SUDO="sudo -n"
  else
    echo "install_cpp_toolchain: not root and no password-less sudo, so apt-get cannot install"
    exit 77
  fi
fi
export DEBIAN_FRONTEND=noninteractive
# shellcheck disable=SC2086
$SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends $PACKAGES >/dev/null || exit 1
if what=$(missing); then
  echo "install_cpp_toolchain: $what still missing after apt-get install"
  exit 1
fi
echo "install_cpp_toolchain: done"
