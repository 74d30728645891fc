"""ReMoS for Blender: generate a reactor's motion from an actor's (reactive two-person synthesis).

Registers without PyTorch: torch is imported on the first generation, never here.
"""
from __future__ import annotations

bl_info = {  # legacy add-on metadata; the extension manifest supersedes it
    "name": "ReMoS Reaction Synthesis",
    "author": "ReMoS for Blender contributors",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "3D View > Sidebar > ReMoS",
    "description": "Generate a reactor's motion from an actor's with the ReMoS diffusion model",
    "category": "Animation",
}

if "bpy" in locals():  # Reload Scripts: pick up edited modules
    import importlib
    for _name in ("torch_env", "model_bridge", "mapping_list", "properties", "jobs", "operators", "preferences", "ui"):
        if _name in locals():
            importlib.reload(locals()[_name])

import bpy  # noqa: E402

from . import jobs, mapping_list, model_bridge, operators, preferences, properties, torch_env, ui  # noqa: E402,F401

_MODULES = (properties, preferences, operators, ui)
_registered = False


def register() -> None:
    """Register properties, preferences, operators and panels (safe to call again after unregister)."""
    global _registered
    if _registered:
        unregister()
    for module in _MODULES:
        module.register()
    _registered = True


def unregister() -> None:
    """Unregister everything register() added."""
    global _registered
    if not _registered:
        return
    for module in reversed(_MODULES):
        module.unregister()
    _registered = False
