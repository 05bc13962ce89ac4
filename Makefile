# The two set-up commands of the README: `make demo` and `make test`. Both build .venv from the
# package registries only, with constraints.txt pinning torch/numpy so pip's cache is reused.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP_FLAGS ?= --disable-pip-version-check -q -c constraints.txt
EXTRAS ?= test
DEMO_TASK ?= pickup_blue_box
DEMO_BANK ?= $(CURDIR)/.demo-bank

.PHONY: venv demo bank-demo test lint bench clean

$(VENV)/.installed-$(EXTRAS): pyproject.toml constraints.txt requirements-minestudio.txt
	@test -x $(PY) || $$(scripts/find-python) -m venv $(VENV)
	$(PY) -m pip install $(PIP_FLAGS) -e '.[$(EXTRAS)]'
	$(PY) -m pip install $(PIP_FLAGS) --no-deps -r requirements-minestudio.txt
	@touch $@

venv: $(VENV)/.installed-$(EXTRAS)

# The main job on the embedded default: tune a shipped BabyAI task with PGT, then prove every
# stored goal still works. Uses its own bank folder (.demo-bank) unless DEMO_BANK is set.
demo: venv
	GOALBANK_HOME=$(DEMO_BANK) $(VENV)/bin/goalbank tune $(DEMO_TASK) --tag prod
	GOALBANK_HOME=$(DEMO_BANK) $(VENV)/bin/goalbank eval --all --baseline --plot $(DEMO_BANK)/eval.png

bank-demo: venv
	GOALBANK_HOME=$(DEMO_BANK) $(PY) examples/bank_demo.py

lint: venv
	$(VENV)/bin/ruff check goalbank adapters cli tests benchmarks examples

test: venv lint
	$(VENV)/bin/pytest $(PYTEST_ARGS)

bench: venv
	$(PY) benchmarks/bank_bench.py

clean:
	rm -rf $(VENV) $(DEMO_BANK) build *.egg-info
