# The README's two commands are `make demo` and `make test`; each sets itself up on first use.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.bench-installed
PYTEST := $(PY) -m pytest

.PHONY: setup demo test test-slow bench stress clean reference

$(STAMP): pyproject.toml constraints.txt scripts/setup_env.sh
	@bash scripts/setup_env.sh

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/bubblebatch simulate shots/demo.toml --overwrite

test: $(STAMP)
	$(PYTEST) -q

test-slow: $(STAMP)
	$(PYTEST) -q -m slow

# The benchmarks' own extra (matplotlib for bench/out/*.png), pinned by constraints.txt; `make test` never needs it.
$(BENCH_STAMP): $(STAMP) pyproject.toml constraints.txt
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[bench]"
	@touch $@

bench: $(BENCH_STAMP)
	$(PY) -m bench

# Random shots from the whole schema, a few frames each, as separate processes (never part of `make test`):
# `make stress STRESS_SHOTS=50` for fewer.
STRESS_SHOTS ?= 200
stress: $(STAMP)
	$(PY) -m bench.stress --shots $(STRESS_SHOTS)

clean:
	rm -rf runs .pytest_cache

reference: $(STAMP)
	$(PY) scripts/update_readme_reference.py
