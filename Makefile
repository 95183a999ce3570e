# Two commands do all the set-up on a fresh machine:
#   make repro   create .venv, then run the whole pipeline on the default profile (dvc repro)
#   make test    create .venv (and, as root, apt-get install chromium if missing), then run
#                the test suite
# torch==2.13.0 is installed first: a bare `torch` requirement in an empty venv would pull a
# multi-GB CUDA build; with 2.13.0 present, the project's range is already satisfied.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export DVC_NO_ANALYTICS := 1
export MLFLOW_DISABLE_TELEMETRY := true
export DO_NOT_TRACK := true

.PHONY: venv browser repro test lint clean-data

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,dist]'
	touch $@

repro: venv
	@git rev-parse --git-dir >/dev/null 2>&1 || { echo "make repro needs a git checkout (dvc)"; exit 2; }
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc repro
	$(BIN)/l2g-exp data stats

# The dashboard test drives Debian's chromium through Playwright (no browser is downloaded).
browser:
	@[ -x /usr/bin/chromium ] || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing chromium (apt-get) for the dashboard test"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
	      >/dev/null; } || echo "chromium could not be installed: the dashboard test fails under CI"; \
	  else \
	    echo "no /usr/bin/chromium and not root: the dashboard test is skipped (fails with CI=true)"; \
	  fi; }

test: venv browser
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m pytest -q

lint: venv
	$(BIN)/ruff check l2g stages tests
	$(BIN)/ruff format --check l2g stages tests

clean-data:
	rm -rf data reports/data
