# The two commands of the README's quick start:
#   make demo   install into .venv and run the main job on the built-in simulation
#   make test   install everything the tests need (also the real-lerobot venv) and run them
# .ci/run calls `make test`.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: install demo test lint lerobot-venv bench clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[sim,test]'
	touch $@

install: $(BIN)/.installed

lerobot-venv:
	.ci/setup-lerobot.sh

lint: install
	$(BIN)/ruff check stagecraft_cli tests

test: install lerobot-venv lint
	$(BIN)/python -m pytest -q

demo: install
	$(BIN)/stagecraft demo

bench: install
	$(BIN)/python tests/bench/run_all.py

clean:
	rm -rf $(VENV) .venv-lerobot .pytest_cache .ruff_cache
