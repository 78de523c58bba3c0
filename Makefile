# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
NETNS := tools/netns-run
STAMP := $(VENV)/.installed
# numba's on-disk caches of every kernel (occ-mocap warm-up), redone when a source changes: a
# node then starts without compiling anything (tests/test_jit_cache.py checks it).
WARM := $(VENV)/.warm
SOURCES := $(shell find src -name '*.py' 2>/dev/null)

.PHONY: install demo test lint bench clean

install: $(WARM)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip >/dev/null
	$(PY) -m pip install -e '.[test]'
	touch $(STAMP)

$(WARM): $(STAMP) $(SOURCES)
	$(VENV)/bin/occ-mocap warm-up --quiet
	touch $(WARM)

demo: $(WARM)
	$(NETNS) $(VENV)/bin/occ-mocap demo

test: $(WARM)
	$(NETNS) $(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests

clean:
	rm -rf $(VENV) build src/*.egg-info
	find src -name '*.nbi' -o -name '*.nbc' | xargs rm -f
