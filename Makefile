# The two set-up commands of the README: `make demo` and `make test`. Both build .venv from the
# package registries only, with constraints.txt pinning torch/numpy so pip's cache is reused.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP_FLAGS ?= --disable-pip-version-check -q -c constraints.txt
EXTRAS ?= test
DEMO_TASK ?= pickup_blue_box
DEMO_BANK ?= $(CURDIR)/.demo-bank
# extra `goalbank tune` options for the demo (the test suite runs a smaller demo through this)
DEMO_TUNE_ARGS ?=

.PHONY: venv demo bank-demo test lint bench clean

# One marker per extra: `make demo` installs the embedded default only (goalbank[demo]),
# `make test` everything the suite imports (goalbank[test] plus MineStudio without its deps).
$(VENV)/.installed-%: pyproject.toml constraints.txt requirements-minestudio.txt
	@test -x $(PY) || $$(scripts/find-python) -m venv $(VENV)
	$(PY) -m pip install $(PIP_FLAGS) -e '.[$*]'
	@if [ "$*" = test ]; then $(PY) -m pip install $(PIP_FLAGS) --no-deps -r requirements-minestudio.txt; fi
	@touch $@

venv: $(VENV)/.installed-$(EXTRAS)

# The main job on the embedded default: tune a shipped BabyAI task with PGT, then prove every
# stored goal still works. Uses its own bank folder (.demo-bank) unless DEMO_BANK is set.
demo: $(VENV)/.installed-demo
	GOALBANK_HOME=$(DEMO_BANK) $(VENV)/bin/goalbank tune $(DEMO_TASK) --tag prod $(DEMO_TUNE_ARGS)
	GOALBANK_HOME=$(DEMO_BANK) $(VENV)/bin/goalbank eval --all --baseline --plot $(DEMO_BANK)/eval.png

bank-demo: $(VENV)/.installed-demo
	GOALBANK_HOME=$(DEMO_BANK) $(PY) examples/bank_demo.py

lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check goalbank adapters cli tests benchmarks examples

test: $(VENV)/.installed-test lint
	@scripts/ensure-chromium
	$(VENV)/bin/pytest $(PYTEST_ARGS)

bench: $(VENV)/.installed-test
	$(PY) benchmarks/bank_bench.py

clean:
	rm -rf $(VENV) $(DEMO_BANK) build *.egg-info
