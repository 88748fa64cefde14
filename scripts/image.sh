#!/usr/bin/env bash
# `make image` / `make test-image`: build docker/Dockerfile on a locally bootstrapped Debian base and
# (test) run tests/deploy/test_image.py against the image.
#
#   scripts/image.sh build [PYTHON]    # engine up → local base → image → engine down
#   scripts/image.sh test  [PYTHON]    # the same, then the container checks with PYTHON's pytest
#
# - Docker: uses a running engine; else installs Debian's docker.io (+ debootstrap) with apt when
#   missing and starts dockerd by hand, with iptables, IP forwarding and masquerading off (published
#   loopback ports go through docker-proxy), and stops it afterwards. Where no engine can be installed
#   or started it prints SKIPPED and exits 0.
# - The base: `debootstrap --variant=minbase bookworm` + python3, imported as $BASE_IMAGE, built once
#   per machine (no registry image is pulled). The Dockerfile is the one users build on the official
#   python:3.11-slim-bookworm.
# - pip inside the build uses this machine's pip configuration, CA bundle and local wheel folders /
#   file indexes, served on loopback for the build (scripts/image_pip_server.py) and passed as BuildKit
#   secrets, so nothing of the machine lands in the context, a layer or the cache key.
# - Everything heavy runs under `nice -n 19 ionice -c3`, dockerd included (its builds and containers
#   inherit that), so other work on the machine keeps priority.
# Records: $ARTIFACTS/image_build.json (size, build time, base time), $STATE/dockerd.log, build.log.
set -euo pipefail
cd "$(dirname "$0")/.."

MODE=${1:?usage: scripts/image.sh build|test [PYTHON]}
PYTHON=${2:-.venv/bin/python}
IMAGE=${IMAGE:-e3grasp:cpu}
BASE_IMAGE=${BASE_IMAGE:-e3grasp-base:bookworm}
STATE=${E3GRASP_IMAGE_STATE:-/var/tmp/e3grasp-image}
ARTIFACTS=${ARTIFACTS:-tests/artifacts}
NICE=(nice -n 19 ionice -c3)
STARTED_DOCKERD=""
PIP_SERVER=""
mkdir -p "$STATE" "$ARTIFACTS"

log() { echo "image.sh: $*" >&2; }
skip() {
    echo "SKIPPED ($MODE-image): $*"
    exit 0
}
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

# The Debian 20.10 CLI has BuildKit built in; a newer CLI without the buildx plugin cannot use it.
docker_cli() {
    if [ -x /usr/bin/docker ]; then echo /usr/bin/docker; else command -v docker || true; fi
}

iptables_digest() { { iptables-save 2>/dev/null || true; ip6tables-save 2>/dev/null || true; } | sed '/^#/d' | sha256sum; }

cleanup() {
    local rc=$?
    if [ -n "$PIP_SERVER" ]; then kill "$PIP_SERVER" 2>/dev/null || true; fi
    if [ -n "$STARTED_DOCKERD" ]; then
        log "stopping the dockerd this script started (pid $STARTED_DOCKERD)"
        kill "$STARTED_DOCKERD" 2>/dev/null || true
        for _ in $(seq 60); do kill -0 "$STARTED_DOCKERD" 2>/dev/null || break; sleep 0.5; done
        if [ -n "${CREATED_DOCKER0:-}" ]; then ip link delete docker0 2>/dev/null || true; fi
        if [ "$(iptables_digest)" != "$IPTABLES_BEFORE" ]; then
            log "WARNING: iptables rules differ from before dockerd started"
            [ "$rc" != 0 ] || rc=1
        else
            log "iptables as before: unchanged"
        fi
    fi
    exit "$rc"
}
trap cleanup EXIT

ensure_engine() {
    DOCKER=$(docker_cli)
    if [ -n "$DOCKER" ] && "$DOCKER" info >/dev/null 2>&1; then
        log "using the running Docker engine"
        return
    fi
    if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null; then
        if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
            skip "no Docker engine here, and installing Debian's docker.io needs root and apt-get"
        fi
        log "installing docker.io and debootstrap with apt"
        if ! DEBIAN_FRONTEND=noninteractive "${NICE[@]}" apt-get install -y -q --no-install-recommends \
            docker.io debootstrap >"$STATE/apt.log" 2>&1; then
            DEBIAN_FRONTEND=noninteractive "${NICE[@]}" apt-get update -q >>"$STATE/apt.log" 2>&1 || true
            DEBIAN_FRONTEND=noninteractive "${NICE[@]}" apt-get install -y -q --no-install-recommends \
                docker.io debootstrap >>"$STATE/apt.log" 2>&1 ||
                skip "apt-get could not install docker.io (see $STATE/apt.log)"
        fi
        DOCKER=$(docker_cli)
    fi
    IPTABLES_BEFORE=$(iptables_digest)
    ip link show docker0 >/dev/null 2>&1 || CREATED_DOCKER0=1
    log "starting dockerd (nice 19, idle I/O; no iptables, no IP forwarding)"
    "${NICE[@]}" dockerd --iptables=false --ip6tables=false --ip-forward=false --ip-masq=false \
        --pidfile "$STATE/dockerd.pid" >"$STATE/dockerd.log" 2>&1 &
    STARTED_DOCKERD=$!
    for _ in $(seq 120); do
        "$DOCKER" info >/dev/null 2>&1 && return
        kill -0 "$STARTED_DOCKERD" 2>/dev/null || break
        sleep 0.5
    done
    tail -5 "$STATE/dockerd.log" >&2 || true
    STARTED_DOCKERD=""
    skip "dockerd does not start here (see $STATE/dockerd.log)"
}

# The first bookworm mirror of this machine's apt sources (deb822 or one-line format).
debian_mirror() {
    local uri
    uri=$(awk '/^URIs:/ { u = $2 } /^Suites:/ && / bookworm( |$)/ && u != "" { print u; exit }' \
        /etc/apt/sources.list.d/*.sources 2>/dev/null || true)
    [ -n "$uri" ] || uri=$(grep -hE '^deb +(\[[^]]*\] +)?[a-z]+://[^ ]+ +bookworm +' \
        /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null | head -1 |
        sed -E 's/^deb +(\[[^]]*\] +)?([^ ]+).*/\2/' || true)
    echo "$uri"
}

ensure_base() {
    if "$DOCKER" image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
        log "base $BASE_IMAGE: present"
        BASE_S=0
        return
    fi
    local started mirror rootfs=$STATE/rootfs
    started=$(now)
    mirror=$(debian_mirror)
    [ -n "$mirror" ] || { log "no bookworm mirror in /etc/apt/sources*: cannot bootstrap the base"; exit 1; }
    log "bootstrapping $BASE_IMAGE (debootstrap minbase bookworm + python3)"
    rm -rf "$rootfs"
    "${NICE[@]}" debootstrap --variant=minbase \
        --include=python3,python3-venv,python-is-python3,ca-certificates,passwd \
        bookworm "$rootfs" "$mirror" >"$STATE/debootstrap.log" 2>&1 ||
        { tail -20 "$STATE/debootstrap.log" >&2; exit 1; }
    # what the official slim images drop too: package lists and caches, docs, man pages, locales
    rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/* "$rootfs"/usr/share/doc/* \
        "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* "$rootfs"/var/log/*.log
    find "$rootfs"/usr/share/locale -mindepth 1 -maxdepth 1 ! -name 'C*' -exec rm -rf {} +
    "${NICE[@]}" tar -C "$rootfs" --numeric-owner -c . |
        "${NICE[@]}" "$DOCKER" import -c 'ENV LANG=C.UTF-8' -m "debootstrap minbase bookworm + python3" - "$BASE_IMAGE" >/dev/null
    rm -rf "$rootfs"
    BASE_S=$(since "$started")
    log "base built in ${BASE_S} s"
}

# The build context: the working tree (default), IMAGE_SOURCE=head for what a fresh clone of HEAD builds
# (a `git archive` snapshot, immune to uncommitted edits), or IMAGE_CONTEXT=DIR.
build_context() {
    if [ -n "${IMAGE_CONTEXT:-}" ]; then
        echo "$IMAGE_CONTEXT"
    elif [ "${IMAGE_SOURCE:-worktree}" = head ]; then
        rm -rf "$STATE/src" && mkdir -p "$STATE/src"
        git archive HEAD | tar -x -C "$STATE/src"
        echo "$STATE/src"
    else
        echo .
    fi
}

build_image() {
    local started pipdir=$STATE/pip secrets=() context
    context=$(build_context)
    rm -rf "$pipdir"
    "${NICE[@]}" "$PYTHON" scripts/image_pip_server.py --pip "$(dirname "$PYTHON")/pip" --out "$pipdir" &
    PIP_SERVER=$!
    for _ in $(seq 100); do [ -f "$pipdir/ready" ] && break; sleep 0.1; done
    [ -f "$pipdir/ready" ] || { log "the pip source server did not start"; exit 1; }
    secrets=(--secret "id=pip.conf,src=$pipdir/pip.conf")
    [ -f "$pipdir/ca.crt" ] && secrets+=(--secret "id=ca.crt,src=$pipdir/ca.crt")
    log "building $IMAGE from $context on $BASE_IMAGE (log: $STATE/build.log)"
    started=$(now)
    if ! DOCKER_BUILDKIT=1 "${NICE[@]}" "$DOCKER" build --progress=plain --network host \
        --build-arg "BASE_IMAGE=$BASE_IMAGE" "${secrets[@]}" -f "$context/docker/Dockerfile" -t "$IMAGE" "$context" \
        >"$STATE/build.log" 2>&1; then
        tail -40 "$STATE/build.log" >&2
        exit 1
    fi
    BUILD_S=$(since "$started")
    kill "$PIP_SERVER" 2>/dev/null || true
    PIP_SERVER=""
    local size cached
    size=$("$DOCKER" image inspect -f '{{.Size}}' "$IMAGE")
    cached=$(grep -c ' CACHED$' "$STATE/build.log" || true)
    printf '{"image": "%s", "base_image": "%s", "size_bytes": %s, "build_s": %s, "base_s": %s, "cached_steps": %s}\n' \
        "$IMAGE" "$BASE_IMAGE" "$size" "$BUILD_S" "$BASE_S" "$cached" | tee "$ARTIFACTS/image_build.json"
    log "built $IMAGE: $(awk -v s="$size" 'BEGIN { printf "%.0f MB", s / 1e6 }'), build ${BUILD_S} s ($cached steps cached)"
}

# The scale-out test's pieces: Debian's nginx on the same base (docker/lb) and docker-compose.
build_lb() {
    if ! command -v docker-compose >/dev/null; then
        log "installing docker-compose with apt"
        DEBIAN_FRONTEND=noninteractive "${NICE[@]}" apt-get install -y -q --no-install-recommends docker-compose \
            >>"$STATE/apt.log" 2>&1 || { log "no docker-compose: the scale-out test is skipped"; return; }
    fi
    local started
    started=$(now)
    if ! DOCKER_BUILDKIT=1 "${NICE[@]}" "$DOCKER" build --progress=plain --network host \
        --build-arg "BASE_IMAGE=$BASE_IMAGE" -t "$LB_IMAGE" docker/lb >"$STATE/build-lb.log" 2>&1; then
        tail -20 "$STATE/build-lb.log" >&2
        exit 1
    fi
    log "built $LB_IMAGE in $(since "$started") s"
    export E3GRASP_LB_IMAGE=$LB_IMAGE
}

ensure_engine
ensure_base
build_image
if [ "$MODE" = test ]; then
    LB_IMAGE=${LB_IMAGE:-e3grasp-lb:nginx}
    tests=(tests/deploy/test_image.py)
    if [ "${E3GRASP_TEST_SCALE:-1}" = 1 ]; then
        build_lb
        tests+=(tests/deploy/test_image_scale.py)
    fi
    # shellcheck disable=SC2086  # PYTEST_ARGS is a list of words
    E3GRASP_TEST_IMAGE=$IMAGE E3GRASP_DOCKER=$DOCKER "$PYTHON" -m pytest -p no:cacheprovider -ra \
        "${tests[@]}" ${PYTEST_ARGS:-}
fi
