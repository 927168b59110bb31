# Two commands on a fresh machine: `make demo` (set up, then the main job) and `make test`
# (set up, then lint, type check and the test suite). Set-up runs once; it reruns when
# pyproject.toml, requirements.lock or scripts/setup.sh change.
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.mapdiag-installed
DEMO_OUT ?= runs/demo
PYTEST_ARGS ?= -n 2

.PHONY: setup demo demo-quick test lint bench lock clean

$(STAMP): pyproject.toml requirements.lock scripts/setup.sh
	bash scripts/setup.sh $(VENV)
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/mapdiag demo --out $(DEMO_OUT)

demo-quick: $(STAMP)
	$(BIN)/mapdiag demo --quick --out runs/demo-quick

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest $(PYTEST_ARGS)

# Newest versions the ranges allow, into requirements.lock (then run make test, commit both).
lock:
	bash scripts/lock.sh

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf runs .pytest_cache .mypy_cache .ruff_cache
