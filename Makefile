# Two commands do everything: `make demo` and `make test`. Each creates .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

BLENDER_PYTHON ?= python3.11
BLENDER_VENV := .venv-blender
BLENDER_STAMP := $(BLENDER_VENV)/.installed

.PHONY: demo test test-blender lint format pictures bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# bpy (the `blender` dependency group) in its own environment: it pins numpy 1.26.
$(BLENDER_STAMP): pyproject.toml
	test -x $(BLENDER_VENV)/bin/python || $(BLENDER_PYTHON) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BLENDER_VENV)/bin/python -m pip install --quiet --group blender
	touch $(BLENDER_STAMP)

demo: $(STAMP)
	$(BIN)/anatomorph demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q

# Blender 4.5 imports the demo's stage headless; compared with the stage (tests/test_blender.py).
test-blender: $(STAMP) $(BLENDER_STAMP)
	ANATOMORPH_BLENDER_PYTHON=$(BLENDER_VENV)/bin/python $(BIN)/python -m pytest -q tests/test_blender.py

# The README's pictures, written into PICTURES (default: the README's own folder).
PICTURES ?= exports/readme

pictures: $(STAMP)
	@echo "README pictures -> $(PICTURES)/"
	$(BIN)/python -m sim.app.readme_pictures --out $(PICTURES)

bench: $(STAMP)
	$(BIN)/anatomorph bench all --json out/bench.json

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) $(BLENDER_VENV) out .pytest_cache .ruff_cache
