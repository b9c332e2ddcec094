# `make run` and `make test` do all set-up on a fresh machine: the virtual environment is
# created when missing, and the package (with its compiled core) is (re)installed whenever
# pyproject.toml, CMakeLists.txt or a C++ source changes.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
CORE    = pyproject.toml CMakeLists.txt $(wildcard cpp/*.hpp cpp/*.cpp cpp/bindings/*.hpp cpp/bindings/*.cpp)

.PHONY: run test install pgo clean

install: $(VENV)/.installed

$(VENV)/.installed: $(CORE)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

# profile-guided optimisation of the core, on top of `make install`: an instrumented build, the
# training workload (examples/pgo_training.py, which leaves the benchmark's scenario out), then the
# build that uses its profile. A later `make install` (after a source change) builds without it.
pgo: install
	rm -f $(VENV)/.installed   # until the optimised build is in: a failed run leaves no instrumented core "installed"
	rm -rf build/pgo
	QPWBC_PGO=generate $(BIN)/python -m pip install --quiet --no-deps -e .
	$(BIN)/python examples/pgo_training.py
	QPWBC_PGO=use $(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(VENV)/.installed

run: install
	MPLBACKEND=Agg $(BIN)/qpwbc run

test: install
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
