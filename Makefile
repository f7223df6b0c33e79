# Two entry points: `make run` (the main job) and `make test` (lint, types, tests).
# Both create .venv and install the project with the CPU build of torch (constraints.txt).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint install speed bench clean

# The install ends by compiling the numba kernels into numba's cache (dzarm.eval.warmup, ~20 s
# of CPU), so that the first `make run` does not.
$(STAMP): pyproject.toml constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "$(PYTHON) is Python %d.%d; the project needs >= 3.11: make PYTHON=python3.11" % sys.version_info[:2])'
	@if [ -d $(VENV) ] && ! $(BIN)/python -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then \
		echo "$(VENV) was made by another Python, or is broken: rebuilding it"; rm -rf $(VENV); fi
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	$(BIN)/python -m pip install -qq -c constraints.txt -e ".[dev]"
	@$(BIN)/python -c "import torch; assert not torch.version.cuda, 'CUDA torch installed'; print('torch', torch.__version__)"
	$(BIN)/python -m dzarm.eval.warmup
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/dzarm eval

LAYERS := envs controllers eval train

# mypy reads module names from folders: link the four folders under build/typecheck/dzarm.
TYPECHECK := build/typecheck/dzarm

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	@mkdir -p $(TYPECHECK)
	@for layer in $(LAYERS); do ln -sfn ../../../$$layer $(TYPECHECK)/$$layer; done
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/pylint --disable=all --enable=duplicate-code --min-similarity-lines=6 --score=n $(LAYERS)

test: lint
	CI=1 $(BIN)/python -m pytest -q

# The single-env comparison of `dzarm speed` alone (against Acrobot-v1).
speed: $(STAMP)
	$(BIN)/python scripts/speed_single_env.py

bench: speed
	@echo "make bench is the old name of make speed"

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
