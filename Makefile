# One entry point for set-up, running and testing. `make serve` and `make test` do all set-up on a
# fresh machine (a venv in .venv with the CPU build of torch that installs from local disk).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup serve detect test test-fast lint typecheck fmt bench protos clean

$(STAMP): pyproject.toml clients/python/pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e clients/python -e '.[dev]'
	-sh scripts/install_browser.sh  # headless Chromium for the demo-page test; idempotent
	touch $(STAMP)

setup: $(STAMP)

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

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
