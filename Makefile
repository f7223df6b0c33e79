# Two entry points: `make run` (the main job) and `make test` (lint, types, tests).
# Both create .venv and install the project with the CPU build of torch (constraints.txt).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint install bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	$(BIN)/python -m pip install -qq -c constraints.txt -e ".[dev]"
	@$(BIN)/python -c "import torch; assert not torch.version.cuda, 'CUDA torch installed'; print('torch', torch.__version__)"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/dzarm eval

# mypy reads module names from folders: link the four folders under build/typecheck/dzarm.
TYPECHECK := build/typecheck/dzarm

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@mkdir -p $(TYPECHECK)
	@for layer in envs controllers eval train; do ln -sfn ../../../$$layer $(TYPECHECK)/$$layer; done
	$(BIN)/mypy
	$(BIN)/lint-imports

test: lint
	CI=1 $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python scripts/bench_single_env.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
