# The two commands: `make run` (the demo) and `make test` (the tests). Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench browser jemalloc clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP) jemalloc
	VNPS_AUTH=false VNPS_DATA_DIR=var/demo $(BIN)/vnps demo

test: $(STAMP) browser jemalloc
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check app workers tests scripts
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python scripts/bench_service.py

# Debian's Chromium for the viewer's browser test (skipped by the test when it is missing).
browser:
	@command -v chromium >/dev/null 2>&1 || (command -v apt-get >/dev/null 2>&1 && \
		(apt-get update -qq && apt-get install -y -qq chromium >/dev/null) || \
		echo "chromium not installed: the browser test will be skipped")

# Debian's jemalloc, the allocator `vnps serve` runs on when it is installed (else the system's malloc).
jemalloc:
	@[ -n "$$(ls /usr/lib/*/libjemalloc.so.2 /usr/lib*/libjemalloc.so.2 2>/dev/null)" ] || \
		(command -v apt-get >/dev/null 2>&1 && (apt-get update -qq && apt-get install -y -qq libjemalloc2 >/dev/null) || \
		echo "libjemalloc2 not installed: the server runs on the system's malloc")

clean:
	rm -rf $(VENV) var .pytest_cache
