# syntax=docker/dockerfile:1
# e3grasp CPU image: multi-stage, slim, non-root, weights (and their ONNX export) baked in.
#
#   docker build -f docker/Dockerfile -t e3grasp:cpu .            # context = repository root
#   docker run --rm -p 8000:8000 -p 50051:50051 e3grasp:cpu        # add: --backend onnx
#
# Every Python package comes at the version of the runtime lock requirements/serve.txt (`make lock`).
# Build args: TORCH_INDEX_URL points pip at a CPU-only torch wheel index, which serves the lock's
# torch==X+cpu (without it pip takes the default build of the same version, which also works on CPUs but
# is far larger); WEIGHTS_CHECK=0 lets the build pass without model/weights/*.safetensors (the container
# then needs --weights or --random-init).

ARG PYTHON_VERSION=3.11

FROM python:${PYTHON_VERSION}-slim-bookworm AS build
ARG TORCH_INDEX_URL=""
ARG WEIGHTS_CHECK=1
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
COPY requirements/serve.txt requirements/serve.txt
# torch first, alone: the biggest and least often changing layer; its dependencies at the locked versions.
RUN grep -v '^torch==' requirements/serve.txt > /tmp/locked.txt && \
    torch_pin="$(grep '^torch==' requirements/serve.txt)" && \
    if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install --no-cache-dir --extra-index-url "$TORCH_INDEX_URL" -c /tmp/locked.txt "$torch_pin"; \
    else \
        pip install --no-cache-dir -c /tmp/locked.txt "${torch_pin%+cpu}"; \
    fi
RUN pip install --no-cache-dir -r /tmp/locked.txt
# Our packages on top, resolving nothing: the lock has every dependency (and setuptools to build them).
COPY clients/python/ clients/python/
RUN pip install --no-cache-dir --no-deps --no-build-isolation ./clients/python
# Only what the service needs: no training/, no tests/ (setuptools skips absent packages).
COPY pyproject.toml README.md ./
COPY e3grasp/ e3grasp/
COPY model/ model/
COPY service/ service/
RUN pip install --no-cache-dir --no-deps --no-build-isolation . && pip check
# Fail the build, not the pod, when the image would ship without weights; export them to ONNX once here
# so that `--backend onnx --onnx-dir /opt/e3grasp/onnx` starts without exporting.
RUN if [ "$WEIGHTS_CHECK" = "1" ]; then \
        python -c "from model.weights import DEFAULT_WEIGHTS as w; assert w.is_file(), f'missing {w}'" && \
        python -m model.onnx_export --out /opt/e3grasp/onnx; \
    else \
        mkdir -p /opt/e3grasp/onnx; \
    fi

FROM python:${PYTHON_VERSION}-slim-bookworm AS runtime
LABEL org.opencontainers.image.title="e3grasp" \
      org.opencontainers.image.description="E3GNet 6-DoF grasp detection service (REST + gRPC), CPU" \
      org.opencontainers.image.licenses="Apache-2.0"
RUN groupadd --system --gid 10001 e3grasp && \
    useradd --system --uid 10001 --gid e3grasp --no-create-home --home-dir /nonexistent \
        --shell /usr/sbin/nologin e3grasp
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
    E3GRASP_DRAIN_TIMEOUT_S=30
WORKDIR /opt/e3grasp
USER 10001:10001
EXPOSE 8000 50051
# Readiness through the real client (REST /readyz); the long start period covers warm-up.
HEALTHCHECK --interval=15s --timeout=5s --start-period=90s --retries=3 \
    CMD ["e3grasp-client", "probe", "http://127.0.0.1:8000", "--n", "1", "--timeout-s", "4"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["e3grasp", "serve"]
CMD []
