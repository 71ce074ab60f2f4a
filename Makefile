# Two commands on a fresh clone: `make serve` and `make test`. Both run `setup` first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup serve test bench clean

setup: $(STAMP)

# torch goes in first and pinned: this machine holds a CPU build of 2.13.0 on disk, while an
# unpinned torch (or one pulled in by another package) downloads a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

serve: setup
	$(BIN)/teleop-study serve

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/teleop-study bench --task pick_place --robot panda --seconds 10 --json

clean:
	rm -rf $(VENV) .pytest_cache
