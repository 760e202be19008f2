# Two entry points for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev
OUT ?= out/demo

.PHONY: demo test lint bench clean wheel-test

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# torch first, pinned to the CPU build (a looser spec can pull a multi-GB CUDA build)
$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[all]"
	touch $(STAMP)

$(DEV_STAMP): $(STAMP)
	$(BIN)/pip install -q -e ".[all,dev]"
	touch $(DEV_STAMP)

demo: $(STAMP)
	$(BIN)/uwbml demo --out $(OUT)

# the suite on TEST_WORKERS processes (pytest-xdist; a test file stays on one process, so its
# module fixtures are built once; BLAS / OpenMP / torch one thread each, the processes are the
# parallelism), then the wheel installed with the core only in a fresh venv (tools/wheel_test.sh)
TEST_WORKERS ?= 2
test: $(DEV_STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile
	bash tools/wheel_test.sh $(BIN)/python

wheel-test: $(DEV_STAMP)
	bash tools/wheel_test.sh $(BIN)/python

lint: $(DEV_STAMP)
	$(BIN)/ruff check uwbml tests benchmarks experiments

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulate.py

clean:
	rm -rf $(VENV) out
