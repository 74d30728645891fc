"""The one import shim for model_core.

Inside the installed extension `model_core` is staged as a subpackage of the add-on; from the
repository (and the PyPI-bpy venv) it is the top-level package. Every add-on module gets
model_core through here, never by its own import.
"""
from __future__ import annotations

import importlib

try:
    from . import model_core as core  # type: ignore[attr-defined]
except ImportError:
    import model_core as core

CORE_NAME = core.__name__


def core_module(name: str):
    """A submodule of model_core, e.g. core_module('retarget')."""
    return importlib.import_module(f"{CORE_NAME}.{name}")
