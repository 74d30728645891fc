"""Real bpy: factory settings and the add-on enabled once per session, an empty scene per test."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy", reason="the bpy module (Blender as a Python module) is not installed")

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # the repository's remos_blender, whatever the editable install says
    sys.path.insert(0, str(REPO))


@pytest.fixture(scope="session", autouse=True)
def remos_addon():
    """Factory settings, then the add-on enabled (registered) once for the whole session."""
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    module = addon_utils.enable("remos_blender", default_set=True, handle_error=None)
    assert module is not None, "remos_blender could not be enabled as an add-on"
    yield module
    addon_utils.disable("remos_blender", default_set=True)


@pytest.fixture
def scene(remos_addon):
    """A fresh empty scene at 30 fps (the add-on and preferences stay as they are)."""
    # read_factory_settings would also reset the preferences (disabling the add-on);
    # read_homefile with the factory startup resets only the file.
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = 30, 1.0
    sc.frame_start, sc.frame_end = 1, 24
    sc.frame_set(1)
    return sc


@pytest.fixture(scope="session")
def random_checkpoint(tmp_path_factory) -> Path:
    """A real ReMoS checkpoint (cpu config, cmu skeleton, 30 fps, window 32) with random weights."""
    import torch

    from model_core.checkpoint import save_checkpoint
    from model_core.config import load_config
    from model_core.model import ReMoS
    from model_core.skeleton import preset

    torch.manual_seed(0)
    model = ReMoS.from_config(load_config("cpu"), preset("cmu"), fps=30.0, window=32)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "random_cmu.pt", model)


@pytest.fixture
def settings(scene, random_checkpoint):
    """scene.remos set for a quick run: the random checkpoint, DDIM (quality Best) with 4 steps."""
    s = scene.remos
    s.checkpoint = str(random_checkpoint)
    s.quality, s.steps, s.seed, s.variations, s.device = "BEST", 4, 42, 1, "CPU"
    return s
