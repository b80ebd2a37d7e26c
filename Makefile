# `make demo` and `make test` are all a new user needs; both set up .venv first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test test-all demo lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

test: install
	$(PY) -m pytest -q

test-all: install
	$(PY) -m pytest -q -m ""

# The main job on its embedded default: button-press, a simulated 10-annotator crowd, PrefMoE, the cpu preset
# (about 30 minutes on 2 cores, plus building the button-press dataset on a fresh machine; README, "Presets").
demo: install
	$(VENV)/bin/prefmoe run --out runs/demo

lint: install
	$(VENV)/bin/ruff check src tests benchmarks

bench: install
	$(VENV)/bin/prefmoe bench speed

clean:
	rm -rf $(VENV) build *.egg-info
