# `make run` and `make test` do all set-up on a fresh machine: the virtual environment is
# created when missing, and the package (with its compiled core) is (re)installed whenever
# pyproject.toml, CMakeLists.txt or a C++ source changes.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
CORE    = pyproject.toml CMakeLists.txt $(wildcard cpp/*.hpp cpp/*.cpp cpp/bindings/*.hpp cpp/bindings/*.cpp)

.PHONY: run test install clean

install: $(VENV)/.installed

$(VENV)/.installed: $(CORE)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

run: install
	MPLBACKEND=Agg $(BIN)/qpwbc run

test: install
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
