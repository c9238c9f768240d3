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

# The quickstart grid on the CPU: queue, train, evaluate into tasrp.db, then every table
# and figure into reports/quickstart/.
demo: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/tasrp run experiments/quickstart.yaml --db tasrp.db
	JAX_PLATFORMS=cpu $(BIN)/tasrp report --all --db tasrp.db --out reports/quickstart
	@echo "Report: reports/quickstart/README.md"

# Two pytest-xdist workers (CI has 2 cores): about 18 min instead of 23 there. The smoke
# grid's tests share one worker (tests/conftest.py), so it trains once.
TEST_WORKERS ?= 2
test: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check tasrp tests bench

clean:
	rm -rf $(VENV) .pytest_cache
