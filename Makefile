# Two entry points for a fresh machine: `make demo` (the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
export XLA_FLAGS ?= --xla_cpu_enable_concurrency_optimized_scheduler=false

.PHONY: demo test lint venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/tasrp env show --scenario gate --seed 3 --out reports/env

test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check tasrp tests bench

clean:
	rm -rf $(VENV) .pytest_cache
