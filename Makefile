# Two entry points: `make run` (the main job) and `make test` (lint, types, the docs site, tests).
# Both create .venv and install the project with the CPU build of torch (constraints.txt).

# bash with pipefail: a recipe whose output goes through a filter still fails when its command does.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint install speed bench clean docs docs-serve screenshot links

# The install ends by compiling the numba kernels into numba's cache (dzarm.eval.warmup, ~20 s
# of CPU), so that the first `make run` does not.
$(STAMP): pyproject.toml constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "$(PYTHON) is Python %d.%d; the project needs >= 3.11: make PYTHON=python3.11" % sys.version_info[:2])'
	@if [ -d $(VENV) ] && ! $(BIN)/python -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then \
		echo "$(VENV) was made by another Python, or is broken: rebuilding it"; rm -rf $(VENV); fi
	@echo "== 1/4 the virtual environment $(VENV), with the newest pip (~10 s)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	@echo "== 2/4 the project and its dev tools, torch's CPU build by constraints.txt (~1.5 min here, more where the wheels download)"
	$(BIN)/python -m pip install --progress-bar off -c constraints.txt -e ".[dev]" \
		| { grep --line-buffered -v -e '^Requirement already satisfied' -e '^  Using cached' \
			-e '^  Downloading' || true; }
	@echo "== 3/4 check that torch is the CPU build"
	@$(BIN)/python -c "import torch; assert not torch.version.cuda, 'CUDA torch installed'; print('torch', torch.__version__)"
	@echo "== 4/4 compile the numba kernels into numba's cache (~25 s here), so that the first run does not"
	$(BIN)/python -m dzarm.eval.warmup
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/dzarm eval

LAYERS := envs controllers eval train

TYPECHECK := build/typecheck/dzarm

# mypy and mkdocstrings (griffe) read module names from folders: link the four folders under
# build/typecheck/dzarm.
links:
	@mkdir -p $(TYPECHECK)
	@for layer in $(LAYERS); do ln -sfn ../../../$$layer $(TYPECHECK)/$$layer; done

lint: $(STAMP) links
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/pylint --disable=all --enable=duplicate-code --min-similarity-lines=6 --score=n $(LAYERS)

test: lint docs
	CI=1 $(BIN)/python -m pytest -q

# The documentation site, strict: a warning (a broken link or anchor, a docstring griffe
# cannot read) fails the build (mkdocs.yml). About 5 s.
docs: $(STAMP) links
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

# The site served with live reload on http://127.0.0.1:8000 while writing pages.
docs-serve: $(STAMP) links
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs serve

# The home page and one tutorial rendered by headless Chromium (Debian's `chromium`, installed
# when missing: root only) from the built site, served on localhost; PNGs in build/screenshots.
SCREENSHOTS := build/screenshots
SCREENSHOT_PAGES := index tutorials/your-controller
SCREENSHOT_PORT ?= 8765

screenshot: docs
	@command -v chromium >/dev/null || { echo "installing Debian's chromium (about 1 min)"; \
		apt-get update -qq && apt-get install -y -qq chromium >/dev/null; }
	@rm -rf $(SCREENSHOTS) && mkdir -p $(SCREENSHOTS)
	@$(BIN)/python -m http.server $(SCREENSHOT_PORT) --bind 127.0.0.1 -d build/site \
		>/dev/null 2>&1 & server=$$!; trap "kill $$server" EXIT; sleep 1; \
	for page in $(SCREENSHOT_PAGES); do \
		out=$(SCREENSHOTS)/$$(echo $$page | tr / -).png; profile=$$(mktemp -d); \
		url=http://127.0.0.1:$(SCREENSHOT_PORT)/$$( [ $$page = index ] || echo $$page/ ); \
		timeout 120 chromium --headless --no-sandbox --disable-gpu --disable-quic \
			--no-first-run --disable-background-networking --disable-component-update \
			--disable-sync --hide-scrollbars --user-data-dir=$$profile \
			--window-size=1280,1100 --screenshot=$$out $$url 2>/dev/null; \
		rm -rf $$profile; test -s $$out && echo "$$out <- $$url"; \
	done
	$(BIN)/python scripts/check_screenshots.py $(foreach p,$(SCREENSHOT_PAGES),$(SCREENSHOTS)/$(subst /,-,$(p)).png)

# The single-env comparison of `dzarm speed` alone (against Acrobot-v1).
speed: $(STAMP)
	$(BIN)/python scripts/speed_single_env.py

bench: speed
	@echo "make bench is the old name of make speed"

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
