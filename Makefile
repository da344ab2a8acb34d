# The two commands of the quick start are `make demo` and `make test`; each installs what it needs.
PYTHON ?= python3
# Where pip finds torch; empty: pip's configured index. Elsewhere, for the CPU build:
# make demo TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=
# Test processes of `make test` (pytest-xdist; each test file stays on one): 2, the CI's cores.
TEST_JOBS ?= 2
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test test-slow lint typecheck clean

install: $(STAMP)

# torch is pinned and installed first: on the project's machines pip takes the CPU build of
# 2.13.0 from local disk; from PyPI, Linux gets a multi-GB CUDA build (see TORCH_INDEX). The
# ray extra is for the tests of `cmpo experiment --backend ray`; nothing else imports it.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(BIN)/pip install --quiet -e '.[dev,ray]'
	touch $(STAMP)

demo: install
	$(BIN)/python -m cmpo.demo

lint: install
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

typecheck: install
	$(BIN)/mypy

test: install lint typecheck
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

# The learning checks that `make test` skips (minutes each; not part of CI's 90 minutes).
test-slow: install
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
