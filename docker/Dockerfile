# e3grasp CPU image: multi-stage, slim, non-root, tini as PID 1, weights + model card (and their ONNX
# export) baked in. Needs BuildKit (the default builder since Docker 23; DOCKER_BUILDKIT=1 on 20.10).
#
#   docker build -f docker/Dockerfile -t e3grasp:cpu .            # context = repository root
#   docker run --rm -p 8000:8000 -p 50051:50051 e3grasp:cpu        # add: --backend onnx
#
# Every Python package comes at the version of the runtime lock requirements/serve.txt (`make lock`).
# Build args:
#   BASE_IMAGE       any Debian bookworm image with python3 (+ venv) and apt; `make image` builds on a
#                    locally bootstrapped one (scripts/image.sh), users on the official slim image.
#   TORCH_INDEX_URL  a CPU-only torch wheel index, which serves the lock's torch==X+cpu. Without it (and
#                    without a pip.conf secret) pip takes the default build of the same version, which
#                    also runs on CPUs but is several GB larger.
#   WEIGHTS_CHECK=0  build without model/weights/*.safetensors (then run with --weights or --random-init).
# Build secrets (optional; never in a layer): `pip.conf` is used as pip's configuration for the install
# steps (and then selects the lock's exact torch==X+cpu pin), `ca.crt` is a CA bundle it may name.
# `make image` passes the machine's own pip configuration this way (scripts/image_pip_server.py).

ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
ARG TORCH_INDEX_URL=""
ARG WEIGHTS_CHECK=1
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
# binutils strips libtorch's symbol tables (about 90 MB); tini (static) is copied into the runtime stage;
# gcc and the C library headers (the base's own libc6 version) compile model/native/kernels.c.
RUN apt-get update && \
    apt-get install -y --no-install-recommends binutils=2.40-2 tini=0.19.0-1+b3 gcc=4:12.2.0-3 \
        libc6-dev="$(dpkg-query -W -f='${Version}' libc6)" && \
    rm -rf /var/lib/apt/lists/*
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
COPY requirements/serve.txt requirements/serve.txt
# torch first, alone: the biggest and least often changing layer; its dependencies at the locked versions.
RUN --mount=type=secret,id=pip.conf --mount=type=secret,id=ca.crt \
    if [ -f /run/secrets/pip.conf ]; then export PIP_CONFIG_FILE=/run/secrets/pip.conf; fi && \
    grep -v '^torch==' requirements/serve.txt > /tmp/locked.txt && \
    torch_pin="$(grep '^torch==' requirements/serve.txt)" && \
    if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install --no-cache-dir --no-compile --extra-index-url "$TORCH_INDEX_URL" -c /tmp/locked.txt "$torch_pin"; \
    elif [ -n "${PIP_CONFIG_FILE:-}" ]; then \
        pip install --no-cache-dir --no-compile -c /tmp/locked.txt "$torch_pin"; \
    else \
        pip install --no-cache-dir --no-compile -c /tmp/locked.txt "${torch_pin%+cpu}"; \
    fi && \
    # C++ headers, CMake files, protoc and libtorch's C++ test binaries build extensions, they do not serve
    t="$(echo /opt/venv/lib/python3*/site-packages/torch)" && \
    rm -rf "$t/include" "$t/share" "$t/test" "$t"/bin/test_* "$t"/bin/protoc* && \
    strip --strip-unneeded "$t/lib/libtorch_cpu.so" "$t/lib/libtorch_python.so"
RUN --mount=type=secret,id=pip.conf --mount=type=secret,id=ca.crt \
    if [ -f /run/secrets/pip.conf ]; then export PIP_CONFIG_FILE=/run/secrets/pip.conf; fi && \
    pip install --no-cache-dir --no-compile -r /tmp/locked.txt && \
    # the packages' own test suites are never imported by the service
    find /opt/venv/lib/python3*/site-packages -depth -type d -name tests -exec rm -rf {} + && \
    rm -rf /opt/venv/lib/python3*/site-packages/onnx/backend/test/data
# Our packages on top, resolving nothing: the lock has every dependency (and setuptools to build them).
COPY clients/python/ clients/python/
RUN pip install --no-cache-dir --no-compile --no-deps --no-build-isolation ./clients/python
# Only what the service needs: no training/, no tests/ (setuptools skips absent packages). samples/ is
# what e3grasp/samples links to: the bundled sample frames ship in the package.
COPY pyproject.toml README.md ./
COPY samples/ samples/
COPY e3grasp/ e3grasp/
COPY model/ model/
COPY service/ service/
RUN pip install --no-cache-dir --no-compile --no-deps --no-build-isolation . && pip check && \
    # bytecode only for the modules the server imports (not all of torch/scipy/sympy: about 170 MB less),
    # written here because the container's root file system is read-only
    PYTHONDONTWRITEBYTECODE='' python -P -c "import importlib, pkgutil, e3grasp.cli, e3grasp_client.cli, model, service; \
[importlib.import_module(m.name) for p in (model, service) for m in pkgutil.walk_packages(p.__path__, p.__name__ + '.')]"
# Fail the build, not the pod, when the image would ship without weights; export them to ONNX once here
# (E3GRASP_ONNX_DIR below) so that the default precision `auto`, which runs onnxruntime on CPUs without native
# bfloat16, and `--backend onnx` start without exporting (the root file system is read-only at run time).
RUN if [ "$WEIGHTS_CHECK" = "1" ]; then \
        python -c "from model.weights import DEFAULT_WEIGHTS as w; assert w.is_file(), f'missing {w}'" && \
        python -m model.onnx_export --out /opt/e3grasp/onnx; \
    else \
        mkdir -p /opt/e3grasp/onnx; \
    fi

FROM ${BASE_IMAGE} AS runtime
LABEL org.opencontainers.image.title="e3grasp" \
      org.opencontainers.image.description="E3GNet 6-DoF grasp detection service (REST + gRPC), CPU" \
      org.opencontainers.image.licenses="Apache-2.0"
RUN groupadd --system --gid 10001 e3grasp && \
    useradd --system --uid 10001 --gid e3grasp --no-create-home --home-dir /nonexistent \
        --shell /usr/sbin/nologin e3grasp
# tini as PID 1: it forwards SIGTERM to the server (which then drains) and reaps zombies.
COPY --from=build /usr/bin/tini-static /usr/bin/tini
COPY --from=build /opt/venv /opt/venv
COPY --from=build /opt/e3grasp /opt/e3grasp
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    OMP_NUM_THREADS=2 \
    E3GRASP_HOST=0.0.0.0 \
    E3GRASP_HTTP_PORT=8000 \
    E3GRASP_GRPC_PORT=50051 \
    E3GRASP_NUM_THREADS=2 \
    E3GRASP_ONNX_DIR=/opt/e3grasp/onnx \
    E3GRASP_DRAIN_TIMEOUT_S=30
WORKDIR /opt/e3grasp
USER 10001:10001
EXPOSE 8000 50051
# Readiness through the real client (REST /readyz); the long start period covers warm-up.
HEALTHCHECK --interval=15s --timeout=5s --start-period=90s --retries=3 \
    CMD ["e3grasp-client", "probe", "http://127.0.0.1:8000", "--n", "1", "--timeout-s", "4"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/bin/tini", "--", "e3grasp", "serve"]
CMD []
