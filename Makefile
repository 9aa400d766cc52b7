# Two commands for a newcomer:  `make demo` (set up + main job)  and  `make test` (set up + tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= runs/twodof
TEST_WORKERS ?= 2

.PHONY: setup demo test benchmark

setup: $(VENV)/.installed

# torch is installed first and pinned: it is a CPU build that pip finds on this machine's disk;
# an open-ended torch requirement would pull a multi-GB CUDA build.
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[test,nastran]"
	touch $@

demo: setup
	$(BIN)/torchnnm backbone twodof --mode 1 --energy-max 100 --out $(OUT)/s11p
	$(BIN)/torchnnm backbone twodof --mode 2 --energy-max 100 --out $(OUT)/s11m

# One BLAS/OpenMP thread per process: on a shared 2-core machine extra threads slow small dense
# solves ~50x. The tests run in TEST_WORKERS processes (pytest-xdist), one test file per process at
# a time, so module fixtures are computed once.
test: setup
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

benchmark: setup
	$(BIN)/python benchmarks/engine.py
