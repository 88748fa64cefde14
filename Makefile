# One entry point for set-up, running and testing. `make serve` and `make test` do all set-up on a
# fresh machine: a venv in .venv with exactly the versions in the lock requirements/dev.txt (the CPU
# build of torch installs from local disk), then our two packages editable on top of it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements/dev.txt
# pip-tools, reading the machine's pip configuration (indexes, find-links) like `pip install` does, so
# the lock holds what pip resolves here. Index and find-links options stay out of the files (they are
# machine settings); our own packages stay out too (installed from the tree, or as wheels).
PIP_COMPILE = CUSTOM_COMPILE_COMMAND="make lock" $(BIN)/pip-compile --quiet --strip-extras \
	--no-emit-index-url --no-emit-find-links --unsafe-package e3grasp --unsafe-package e3grasp-client

.PHONY: setup lock serve detect test test-fast lint typecheck fmt bench protos dist clean

$(STAMP): $(LOCK) pyproject.toml clients/python/pyproject.toml model/native/kernels.c
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r $(LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e clients/python -e .
	$(BIN)/pip check  # fails when pyproject.toml asks for something the lock lacks: run `make lock`
	-sh scripts/install_browser.sh  # headless Chromium for the demo-page test; idempotent
	# where `auto` runs onnxruntime (no native bf16), export its graphs of the bundled weights once, now
	$(BIN)/python -m model.precision
	touch $(STAMP)

setup: $(STAMP)

# Upgrade dependencies: re-resolve every pin to the newest release pyproject.toml allows (or only
# PKG=name), install the new lock, and regenerate the gRPC code with the newly locked grpcio-tools
# (protos/generate.py also raises the client's grpcio/protobuf floors to what that code demands).
lock: $(STAMP)
	$(PIP_COMPILE) $(if $(PKG),--upgrade-package $(PKG),--upgrade) -o $(LOCK) requirements/dev.in
	$(PIP_COMPILE) --upgrade -o requirements/serve.txt requirements/serve.in
	$(BIN)/pip install -q -r $(LOCK)
	$(BIN)/python protos/generate.py
	$(BIN)/pip install -q --no-deps --no-build-isolation -e clients/python -e .
	$(BIN)/pip check
	touch $(STAMP)

serve: $(STAMP)
	$(BIN)/e3grasp serve $(ARGS)

detect: $(STAMP)
	$(BIN)/e3grasp detect --rgb samples/scene_0000/rgb.png --depth samples/scene_0000/depth.png \
		--intrinsics samples/scene_0000/intrinsics.json --output grasps.json $(ARGS)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest $(ARGS)

test-fast: $(STAMP)
	$(BIN)/pytest -m "not slow" $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The service and the client package (the model's torch code is not annotated for mypy yet).
typecheck: $(STAMP)
	$(BIN)/mypy --ignore-missing-imports --follow-imports=silent clients/python/e3grasp_client service

fmt: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/e3grasp bench model --json

protos: $(STAMP)
	$(BIN)/python protos/generate.py

# Wheels + sdists of e3grasp (weights, model card, samples inside) and e3grasp-client in $(DIST)/, built
# with the locked setuptools (no isolated build env, so nothing unpinned is fetched). Each wheel is
# built from its sdist, so a file missing from an sdist is missing from the wheel too.
DIST ?= dist
dist: $(STAMP)
	rm -rf $(DIST)
	$(BIN)/python -m build --no-isolation --outdir $(DIST) .
	$(BIN)/python -m build --no-isolation --outdir $(DIST) clients/python
	rm -rf clients/python/build
	ls -l $(DIST)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache dist

# ---------------------------------------------------------------- C++ client (clients/cpp, issue 18)
# `make cpp` builds clients/cpp/build (apt-installing the toolchain when missing); `make test-cpp` runs
# its ctest suite against real `e3grasp serve` processes on loopback. Both print SKIPPED and succeed
# only where the toolchain is missing and apt is unavailable.
.PHONY: cpp test-cpp
cpp:
	sh clients/cpp/ci.sh build $(abspath $(BIN))/python

test-cpp: $(STAMP)
	sh clients/cpp/ci.sh test $(abspath $(BIN))/python

# ---------------------------------------------------------------- container image (docker/, issue 17)
# `make image` builds docker/Dockerfile as e3grasp:cpu on a locally bootstrapped Debian base (apt-installing
# docker.io / debootstrap and starting dockerd when missing, stopping it afterwards; scripts/image.sh);
# `make test-image` then runs the container checks of tests/deploy/test_image.py. Both print SKIPPED and
# succeed only where no Docker engine can be installed or started.
.PHONY: image test-image
image: $(STAMP)
	bash scripts/image.sh build $(abspath $(BIN))/python

test-image: $(STAMP)
	bash scripts/image.sh test $(abspath $(BIN))/python
