# Two entry points for a new user: `make demo` and `make test`.
# Both create .venv with python3.11 (once) and install from this repository's own files.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): requirements-dev.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

.PHONY: venv demo test bench extension
venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m remos_blender.demo

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) -m model_core bench

extension: $(STAMP)
	$(PY) tools/build_extension.py
