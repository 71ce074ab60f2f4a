# Two commands on a fresh clone: `make serve` and `make test`. Both run `setup` first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# The installers themselves are pinned too; bump them on purpose.
PIP_VERSION := 26.3.1
UV_VERSION := 0.13.15

# `make lock`: uv lives in its own scratch venv (gitignored), never in .venv.
LOCK_VENV := .venv-lock
UV := $(LOCK_VENV)/bin/uv
UV_STAMP := $(LOCK_VENV)/.uv-$(UV_VERSION)
# Where the CPU build of torch lies (a folder, or a page of links to the wheel files).
FIND_LINKS ?= /opt/wheels
# `make lock UPGRADE=mujoco` (or UPGRADE="mujoco numpy") lets only those packages move.
UPGRADE ?=
# Any other `uv pip compile` flag, e.g. LOCK_ARGS=--upgrade to move every pin.
LOCK_ARGS ?=

.PHONY: setup lock serve test bench bench-browser checkpoints clean

setup: $(STAMP)

# `make setup` installs exactly requirements.lock: every package pinned, with its hashes, and
# --no-deps so that pip resolves nothing. torch is pinned there to the CPU build of 2.13.0 on
# this machine's disk (pip finds it through its find-links); since nothing resolves, no package
# can pull an unpinned torch, i.e. a multi-GB CUDA build. The lock also pins setuptools, the build
# backend, so the editable install of the project downloads nothing.
$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet pip==$(PIP_VERSION)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

$(UV_STAMP):
	test -x $(LOCK_VENV)/bin/python || $(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install --quiet uv==$(UV_VERSION)
	touch $(UV_STAMP)

# Regenerates requirements.lock from pyproject.toml (runtime deps, the dev and cluster extras and
# the build-system requires; the cluster extra is its own so that an install without Ray stays
# possible, but the dev/test environment runs the cluster tests and so locks it too). Existing pins stay unless UPGRADE names them (or LOCK_ARGS=--upgrade).
lock: $(UV_STAMP)
	$(LOCK_VENV)/bin/python -c 'import tomllib; print(*tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"], sep="\n")' > $(LOCK_VENV)/build-system.in
	$(UV) pip compile pyproject.toml $(LOCK_VENV)/build-system.in --extra dev --extra cluster --generate-hashes \
		--python-version 3.11 --find-links $(FIND_LINKS) $(addprefix --upgrade-package ,$(UPGRADE)) \
		$(LOCK_ARGS) --custom-compile-command 'make lock' -o requirements.lock >/dev/null

serve: setup
	$(BIN)/teleop-study serve

test: setup
	$(BIN)/python -m pytest -q

# Rebuilds every shipped action-map checkpoint from models/checkpoints/recipes.yaml, from scratch
# (demonstrations, training, verify, screen), and its manifest; see models/checkpoints/README.md.
checkpoints: setup
	$(BIN)/teleop-study train-recipes --jobs 2

bench: setup
	$(BIN)/teleop-study bench --task pick_place --robot panda --seconds 10 --json

# The participant's trial page in headless Chromium: input rate beside the drawing viewer.
bench-browser: setup
	$(BIN)/teleop-study bench-browser --viewport 1280x800 900x600 --viewer own-site same-origin

clean:
	rm -rf $(VENV) $(LOCK_VENV) .pytest_cache
