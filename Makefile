# The two commands of the README: `make demo` and `make test`. Both set themselves up.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

# FASTSim, the detailed model `wavebench energy fit` reduces (pyproject's extra `fit`). Its 2.1.5
# wheel declares numpy < 2.1 and pandas < 3, but wavebench uses only its Rust core, which runs
# with the locked numpy and pandas: it is installed without its declared dependencies.
FASTSIM := fastsim==2.1.5

.PHONY: demo demo-quick test lint lint-imports bench setup system clean lock

# The locks (hashes included): requirements/runtime.lock, what `pip install wavebench` needs, for
# the image (runtime-sumo.lock with SUMO, local-aws.lock with the moto endpoint of
# docker-compose.yml); requirements/dev.lock, that plus the extras sumo, study, local-aws and dev,
# for this checkout.
# Bytecode is compiled at install: every later process starts without compiling its imports.
$(STAMP): pyproject.toml requirements/dev.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check uv
	$(BIN)/uv pip install -q --compile-bytecode -p $(BIN)/python -r requirements/dev.lock
	$(BIN)/uv pip install -q --compile-bytecode -p $(BIN)/python --no-deps -e .
	$(BIN)/uv pip install -q --compile-bytecode -p $(BIN)/python --no-deps $(FASTSIM)
	touch $(STAMP)

# Re-resolve both locks after a change of pyproject.toml's dependencies (keeps the pinned versions
# that still fit; `make lock UPGRADE=--upgrade` takes the newest).
LOCK := $(BIN)/uv pip compile pyproject.toml -p 3.11 --generate-hashes -q --custom-compile-command "make lock" $(UPGRADE)
lock: setup
	$(LOCK) -o requirements/runtime.lock
	$(LOCK) --extra sumo -o requirements/runtime-sumo.lock
	$(LOCK) --extra local-aws -o requirements/local-aws.lock
	$(LOCK) --extra dev --extra sumo --extra study --extra local-aws -o requirements/dev.lock

setup: $(STAMP)

# System packages the tests and benchmarks drive: headless Chromium (Playwright drives it),
# Debian's docker-compose, which validates docker-compose.yml without a Docker engine, and wrk,
# the load generator of bench/bench_web.py.
SYSTEM_PKGS := chromium chromium-driver docker-compose wrk
system:
	@missing=""; for p in $(SYSTEM_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing$$missing"; apt-get update -qq && \
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; fi

demo: setup
	$(BIN)/wavebench demo

demo-quick: setup
	$(BIN)/wavebench demo --quick

lint: setup
	$(BIN)/ruff check .

# The floors of docs/architecture.md, as import-linter contracts in pyproject.toml. import-linter
# reads a package from one directory, so it runs on a view of links laid out as the wheel is
# (pyproject's package-dir mapping: wavebench/sim -> sim/, ...; tests/import_view.py).
IMPORT_VIEW := build/import-view

lint-imports: setup
	$(BIN)/python tests/import_view.py . $(IMPORT_VIEW)
	cd $(IMPORT_VIEW) && PYTHONPATH=. $(CURDIR)/$(BIN)/lint-imports $(CURDIR)/pyproject.toml --no-cache

test: setup system
	$(BIN)/ruff check .
	$(MAKE) --no-print-directory lint-imports
	$(BIN)/python -m pytest -q --durations=25

bench: setup system
	for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
