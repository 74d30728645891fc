# Two entry points for a new user: `make demo` and `make test`.
# Both create their virtual environments with python3.11 (once) and install from this
# repository's own files (pinned requirements + the package in editable mode).
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Blender 4.5 LTS, to prove the pre-5.0 animation API paths (slotted actions, fcurves).
LTS := .venv-lts
LTS_STAMP := $(LTS)/.installed

$(STAMP): requirements-dev.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

$(LTS_STAMP): requirements-lts.txt pyproject.toml
	test -x $(LTS)/bin/python || $(PYTHON) -m venv $(LTS)
	$(LTS)/bin/python -m pip install --quiet --upgrade pip
	$(LTS)/bin/python -m pip install --quiet -r requirements-lts.txt
	$(LTS)/bin/python -m pip install --quiet --no-deps -e .
	touch $(LTS_STAMP)

.PHONY: venv demo test test-lts bench extension experiments
venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m remos_blender.demo

test: $(STAMP) $(LTS_STAMP)
	$(PY) -m pytest -q tests
	$(LTS)/bin/python -m pytest -q tests/blender

test-lts: $(LTS_STAMP)
	$(LTS)/bin/python -m pytest -q tests/blender

bench: $(STAMP)
	$(PY) -m model_core bench
	$(PY) tools/bench_bake.py
	$(PY) tools/bench_generate.py
	$(PY) -m model_core quality
	$(PY) -m model_core interaction

extension: $(STAMP)
	$(PY) tools/build_extension.py
