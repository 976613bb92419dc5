# Two commands set everything up on a fresh machine: `make demo` and `make test`.
# Headless rendering needs Debian's libosmesa6 (`make system-deps`, run as root).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: venv system-deps demo test test-fast lint bench clean

system-deps:
	@if ! ldconfig -p | grep -q libOSMesa; then \
		apt-get update && apt-get install -y --no-install-recommends libosmesa6; fi

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# Pinned torch + torchvision first (both lie on the machines' local disk), so nothing asks
	# for a bare `torch` later. timm needs an importable torchvision, and PyPI's torchvision
	# does not load beside the 2.13.0 CPU build (`torchvision::nms does not exist`); 2.14.1
	# with 0.29.1 does (a CUDA build that runs on the CPU; ~90 s to install from disk).
	$(BIN)/pip install --quiet torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

venv: system-deps $(BIN)/.installed

# The main job on the embedded defaults: a real evaluation of the shipped reference agent
# (task-conditioned adapters on the shipped cpu-scale encoder) on the 12 known tasks'
# validation seeds, with progress and the results table, and the contact sheet of all 27 tasks.
demo: venv
	$(BIN)/cortexmt-eval --agent adapters --tasks known --split val --episodes 2 \
		--workers 2 --out build/demo-adapters.json --overwrite
	$(BIN)/cortexmt-tasks --render build/tasks.png

test: venv
	$(BIN)/ruff check cortexmt envs policies tests benchmarks examples
	$(BIN)/cortexmt-leaderboard validate
	$(BIN)/cortexmt-leaderboard render --check
	$(BIN)/python -m cortexmt.policies.paper --check
	$(BIN)/pytest -q

# While working: everything but the end-to-end checks marked slow (CI runs `make test`).
test-fast: venv
	$(BIN)/ruff check cortexmt envs policies tests benchmarks examples
	$(BIN)/pytest -q -m "not slow"

bench: venv
	$(BIN)/python benchmarks/env_step.py

clean:
	rm -rf $(VENV) build *.egg-info
