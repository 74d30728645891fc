"""Registration, settings, preferences and the torch check, with the real bpy."""
from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys
import textwrap

import bpy
import pytest

import remos_blender
from remos_blender import preferences, torch_env

OPERATORS = ("generate_reaction", "pin_selected", "unpin_selected", "clear_pins", "inbetween_keyed",
             "create_reactor", "detect_mapping")
SETTINGS = ("actor", "reactor", "model", "checkpoint", "quality", "hand_contact", "cleanup", "steps", "guidance",
            "contact_threshold", "seed", "variations", "device", "frame_range", "frame_start", "frame_end",
            "progress", "status", "last_seed", "last_seconds", "pins")


def _registered() -> bool:
    return hasattr(bpy.types.Scene, "remos") and hasattr(bpy.types, "REMOS_PT_main")


def test_register_unregister_twice(scene):
    assert _registered()
    for _ in range(2):
        remos_blender.unregister()
        assert not _registered()
        assert not hasattr(bpy.types, "REMOS_OT_generate_reaction")
        remos_blender.register()
        assert _registered()
    remos_blender.register()  # registering while registered re-registers instead of failing
    assert _registered()
    for name in OPERATORS:
        assert getattr(bpy.ops.remos, name).poll() in (True, False)  # exists and polls
    assert bpy.ops.remos.clear_pins() == {"FINISHED"}


def test_addon_disable_enable_twice(scene):
    import addon_utils
    for _ in range(2):
        addon_utils.disable("remos_blender", default_set=True)
        assert not _registered()
        assert addon_utils.enable("remos_blender", default_set=True, handle_error=None) is not None
        assert _registered()


def test_public_surface(scene):
    s = scene.remos
    for name in SETTINGS:
        assert hasattr(s, name), name
    assert bpy.types.REMOS_PT_main.bl_category == "ReMoS"
    assert bpy.types.REMOS_PT_main.bl_space_type == "VIEW_3D"
    from model_core.settings import QUALITIES
    items = {i.identifier for i in s.bl_rna.properties["quality"].enum_items}
    assert {i.lower() for i in items} == set(QUALITIES)
    devices = {i.identifier for i in s.bl_rna.properties["device"].enum_items}
    assert devices == {"AUTO", "CPU", "CUDA", "MPS"}
    assert "UNDO" in bpy.types.REMOS_OT_generate_reaction.bl_options


def test_panel_defaults_are_the_settings_defaults(scene):
    """At its defaults the panel asks for GenerationSettings() (the CLI's defaults) with no overrides:
    the checkpoint's stored config at quality Fast. An Advanced setting the user sets becomes an
    override; untouched ones start where model_core's SamplerConfig does."""
    from model_core.config import SamplerConfig
    from model_core.settings import GenerationSettings
    from remos_blender import model_bridge

    s, core, props = scene.remos, SamplerConfig(), scene.remos.bl_rna.properties
    assert model_bridge.Request.from_scene(scene).settings == dataclasses.replace(
        GenerationSettings(), threads=preferences.cpu_threads())
    for panel, field in (("guidance", "guidance"), ("contact_threshold", "contact_threshold"),
                         ("contact_guidance", "contact_guidance"), ("key_falloff", "constraint_falloff"),
                         ("reaction_strength", "reaction_strength"), ("relocation_speed", "relocation_speed")):
        assert props[panel].default == pytest.approx(getattr(core, field)), panel
    s.relocation_speed, s.plan_steps, s.long_clips, s.steps = 1.25, False, "CONTINUE", 12
    settings = model_bridge.Request.from_scene(scene).settings
    assert dict(settings.overrides) == {"sampler.relocation_speed": 1.25, "cleanup.steps": False,
                                        "sampler.long_clips": "continue", "sampler.steps": 12}
    s.long_clips = "MODEL"                                  # the model's own mode: no override
    assert "sampler.long_clips" not in dict(model_bridge.Request.from_scene(scene).settings.overrides)
    modes = {i.identifier for i in props["long_clips"].enum_items} - {"MODEL"}
    for mode in modes:
        dataclasses.replace(core, long_clips=mode.lower())          # each is a valid sampler mode
    assert bpy.ops.remos.use_model_values() == {"FINISHED"}
    assert model_bridge.Request.from_scene(scene).settings.overrides == ()
    s.quality, s.hand_contact, s.cleanup, s.seed, s.variations = "BEST", False, False, 3, 2
    s.reaction_from_model, s.reaction_strength, s.device = False, 0.75, "CPU"
    assert model_bridge.Request.from_scene(scene).settings == GenerationSettings(
        quality="best", hand_contact=False, clean_up=False, seed=3, variations=2, reaction_strength=0.75,
        device="cpu", threads=preferences.cpu_threads())


def test_model_list_follows_the_checkpoint(scene, tmp_path):
    """The Model list shows the installed model the checkpoint names (the first for ''), and Other
    file for any other path, with its file field shown."""
    from remos_blender import model_bridge, ui

    s = scene.remos
    installed = model_bridge.installed_checkpoints()
    assert installed and s.model == str(installed[0]) and s.checkpoint == ""
    assert "checkpoint" not in ui.visible_settings(s)
    s.model = "FILE"
    assert s.model == "FILE" and "checkpoint" in ui.visible_settings(s)
    s.model = str(installed[0])
    assert s.checkpoint == str(installed[0]) and s.model == str(installed[0])
    s.checkpoint = str(tmp_path / "mine.pt")
    assert s.model == "FILE"


def test_actor_picker_takes_armatures_only(scene):
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    empty = bpy.data.objects.new("Empty", None)
    poll = scene.remos.bl_rna.properties["actor"]
    assert poll.fixed_type.identifier == "Object"
    from remos_blender.properties import _is_armature
    assert _is_armature(None, arm) and not _is_armature(None, empty)


def test_torch_status_reports_version_and_devices():
    import torch
    ok, version, devices, reason = torch_env.torch_status(refresh=True)
    assert ok and reason == ""
    assert version == torch.__version__
    assert devices[0] == "cpu"


def test_torch_status_when_torch_cannot_be_imported(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` now raises ImportError
    try:
        ok, version, devices, reason = torch_env.torch_status(refresh=True)
        assert not ok and version == "" and devices == []
        assert "Install PyTorch" in reason
    finally:
        monkeypatch.undo()
        torch_env.forget()
    assert torch_env.torch_status()[0]


def test_addon_registers_without_torch_and_says_why_generate_cannot_run(tmp_path):
    # A fresh Blender process where torch is not importable at all.
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(remos_blender.__path__[0].rsplit('/', 1)[0])!r})
        class NoTorch:
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("torch blocked for this test")
        sys.meta_path.insert(0, NoTorch())
        import bpy, addon_utils
        bpy.ops.wm.read_factory_settings(use_empty=True)
        assert addon_utils.enable("remos_blender", default_set=True, handle_error=None)
        assert "torch" not in sys.modules
        for name in ("Actor", "Reactor"):
            arm = bpy.data.armatures.new(name)
            obj = bpy.data.objects.new(name, arm)
            bpy.context.scene.collection.objects.link(obj)
        s = bpy.context.scene.remos
        s.actor, s.reactor = bpy.data.objects["Actor"], bpy.data.objects["Reactor"]
        try:
            bpy.ops.remos.generate_reaction()
        except RuntimeError as exc:
            print("MESSAGE:", exc)
        print("ACTIONS:", len(bpy.data.actions))
        addon_utils.disable("remos_blender", default_set=True)
        print("DISABLED")
    """)
    path = tmp_path / "no_torch.py"
    path.write_text(script)
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "MESSAGE:" in out.stdout and "PyTorch cannot be imported" in out.stdout
    assert "Install PyTorch" in out.stdout
    assert "ACTIONS: 0" in out.stdout and "DISABLED" in out.stdout


def test_install_torch_refuses_when_offline(scene):
    assert not bpy.app.online_access  # the bpy module starts offline
    prefs = preferences.addon_prefs()
    assert prefs is not None
    with pytest.raises(RuntimeError, match="Allow Online Access"):
        bpy.ops.remos.install_torch()
    assert "Allow Online Access" in prefs.install_result


def test_site_packages_option_makes_a_module_importable(scene, tmp_path):
    site = tmp_path / "site-packages"
    (site / "remos_probe_pkg").mkdir(parents=True)
    (site / "remos_probe_pkg" / "__init__.py").write_text("VALUE = 'from the chosen site-packages'\n")
    with pytest.raises(ImportError):
        importlib.import_module("remos_probe_pkg")
    prefs = preferences.addon_prefs()
    try:
        prefs.site_packages = str(site)
        module = importlib.import_module("remos_probe_pkg")
        assert module.VALUE == "from the chosen site-packages"
        assert "torch" in prefs.install_result  # says whether torch was found there
    finally:
        prefs.site_packages = ""
        sys.modules.pop("remos_probe_pkg", None)
        if str(site) in sys.path:
            sys.path.remove(str(site))


def test_missing_site_packages_folder_is_reported(scene, tmp_path):
    prefs = preferences.addon_prefs()
    before = list(sys.path)
    try:
        prefs.site_packages = str(tmp_path / "nope")
        assert "does not exist" in prefs.install_result
        assert sys.path == before
    finally:
        prefs.site_packages = ""


def test_pip_runner_reports_a_failed_install_without_network(tmp_path):
    # No packages named: pip fails at once, offline, through the same subprocess + reader
    # thread the Install PyTorch button uses (which is never run for real in tests).
    target = preferences.install_target()
    assert preferences.pip_command(target) == [sys.executable, "-m", "pip", "install", "--upgrade",
                                               "--target", str(target), "torch"]
    job = preferences.PipInstall(tmp_path / "target", packages=())
    import time
    deadline = time.monotonic() + 60
    while not job.done and time.monotonic() < deadline:
        time.sleep(0.05)
    assert job.done and job.returncode != 0
    assert any("requirement" in line.lower() for line in job.lines), job.lines
