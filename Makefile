# `make run` and `make test` do all set-up on a fresh machine: the virtual environment is
# created when missing, and the package (with its compiled core) is (re)installed whenever
# pyproject.toml, CMakeLists.txt or a C++ source changes.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
CORE    = pyproject.toml CMakeLists.txt $(wildcard cpp/*.hpp cpp/*.cpp cpp/bindings/*.hpp cpp/bindings/*.cpp)

.PHONY: run test install clean

install: $(VENV)/.installed

# The core is built profile-guided: an instrumented build (QPWBC_PGO=generate), the training
# workload (examples/pgo_training.py: closed loops and hard states of every shipped scenario but the
# benchmark's), then the build that lays out and inlines the hot path by that profile
# (QPWBC_PGO=use). Both link-time optimise, as a plain build does.
# `make install PGO=off` (or `make test PGO=off`) builds once, without a profile: quicker, slower core.
PGO ?= on
ifneq ($(PGO),$(filter $(PGO),on off))
$(error PGO: expected on or off, got '$(PGO)')
endif

$(VENV)/.installed: $(CORE) examples/pgo_training.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
ifeq ($(PGO),on)
	rm -rf build/pgo
	QPWBC_PGO=generate $(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python examples/pgo_training.py
	QPWBC_PGO=use $(BIN)/python -m pip install --quiet --no-deps -e .
else
	QPWBC_PGO= $(BIN)/python -m pip install --quiet -e '.[test]'
endif
	touch $@

run: install
	MPLBACKEND=Agg $(BIN)/qpwbc run

test: install
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
