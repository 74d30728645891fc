"""One product: the CLI's `generate` and the add-on's Generate reaction, each at its defaults, give the
same reactor on the same actor and seed (the bundled starter model, real bpy), and the sidebar shows
at most ten settings with its sub-panels closed."""
from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

from model_core.cli import generate
from model_core.__main__ import main as cli
from model_core.choreography import handshake_actor
from model_core.motion.bvh import joint_positions_for, read_bvh
from model_core.settings import STARTER, GenerationSettings
from remos_blender import model_bridge, rig_mapping, scene_io, ui
from remos_blender.bake import assign_result, bake_reaction
from remos_blender.rig_builder import build_cmu_rig


def _model_joints(obj, skeleton, f0: int, f1: int) -> np.ndarray:
    """(F, J, 3) model-space joints of a rig as Blender evaluates it."""
    mapping = rig_mapping.resolve_mapping(obj, skeleton)
    world = scene_io.read_joint_tracks(bpy.context, obj, mapping, skeleton, f0, f1)
    return scene_io.to_model_space(world, bpy.context.scene)


def test_cli_and_addon_defaults_give_the_same_reactor(scene, tmp_path):
    """The demo's handshake actor keyed on a CMU rig: the add-on's operator with the panel untouched
    (reactor made by Create reactor), and `generate` with only --actor/--out on the same actor as the
    add-on reads it (.npz), written as a BVH on the actor's bones. Seed 0 both ways."""
    if not STARTER.is_file():
        pytest.skip(f"the starter checkpoint {STARTER} is not present")
    positions, skeleton = handshake_actor(fps=30.0, seconds=6.0)
    frames = positions.shape[0]
    scene.frame_start, scene.frame_end = 1, frames
    actor = build_cmu_rig("Actor")
    mapping = rig_mapping.resolve_mapping(actor, skeleton)
    action = bake_reaction(actor, scene_io.from_model_space(positions, scene), mapping, skeleton, 1, "Actor_handshake")
    assign_result(actor, action, keep_previous=False)
    s = scene.remos
    s.actor = actor
    with bpy.context.temp_override(active_object=actor, selected_objects=[actor]):
        assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    request = model_bridge.Request.from_scene(scene)
    assert request.settings.overrides == () and request.settings.quality == GenerationSettings().quality
    assert request.settings.model == "" and model_bridge.default_checkpoint() == STARTER
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}, s.status
    assert s.last_seed == 0
    addon = _model_joints(s.reactor, skeleton, 1, frames)

    actor_joints = _model_joints(actor, skeleton, 1, frames)      # what the add-on fed the pipeline
    clip = tmp_path / "actor.npz"
    np.savez(clip, positions=actor_joints, fps=30.0, skeleton=json.dumps(skeleton.describe()))
    out = tmp_path / "reactor.bvh"
    argv = ["--actor", str(clip), "--out", str(out)]
    generated = generate.reaction(generate.parser().parse_args(argv))[0][0]   # the joints generate writes
    assert generated.shape == addon.shape == (frames, skeleton.num_joints, 3)
    gap = np.linalg.norm(generated - addon, axis=-1)
    moved = np.linalg.norm(addon - addon[0], axis=-1).max()
    print(f"\nCLI vs add-on at their defaults ({frames} frames, starter, seed 0): {gap.max() * 1000:.4f} mm at "
          f"most, median {np.median(gap) * 1000:.4f} mm; the reactor moves {moved:.2f} m")
    assert moved > 0.1                     # a real reaction, not a still pose
    assert gap.max() <= 1e-3, f"the CLI and the add-on differ by up to {gap.max() * 1000:.2f} mm"

    # the file the command writes carries the same reactor (the hierarchy made from the .npz hangs each
    # thumb tip off the hand beside the index finger, so the hand's rotation carries it rigidly: the
    # tips are left out here; a BVH actor with thumb bones of its own carries them, tests/blender/test_cli_bvh.py)
    assert cli(["generate", *argv]) == 0
    written = joint_positions_for(skeleton, read_bvh(out), 1.0)
    own = [j for j, name in enumerate(skeleton.joint_names) if name not in ("LThumbEnd", "RThumbEnd")]
    file_gap = np.linalg.norm(written[:, own] - addon[:, own], axis=-1).max()
    print(f"the written BVH vs the add-on: {file_gap * 1000:.4f} mm at most ({len(own)} joints)")
    assert file_gap <= 1e-3


def test_the_sidebar_shows_at_most_ten_settings_with_its_sub_panels_closed(scene):
    """The main panel lays out ui.visible_settings (draw() iterates it): at defaults nine settings;
    the sub-panels that hold settings (Advanced, Bone Mapping) start closed."""
    s = scene.remos
    shown = ui.visible_settings(s)
    assert shown == ["actor", "reactor", "model", "quality", "hand_contact", "cleanup", "seed", "variations",
                     "frame_range"]
    assert "visible_settings" in ui.REMOS_PT_main.draw.__code__.co_names
    for name in shown:
        assert name in s.bl_rna.properties, name
    s.frame_range = "CUSTOM"   # Start and End appear only with a custom range
    assert ui.visible_settings(s)[-2:] == ["frame_start", "frame_end"] and len(ui.visible_settings(s)) == 11
    s.frame_range = "ACTOR"
    assert len(ui.visible_settings(s)) <= 10
    children = [cls for cls in ui.CLASSES if getattr(cls, "bl_parent_id", "") == "REMOS_PT_main"]
    assert {cls.bl_label for cls in children} == {"Bone Mapping", "Pins", "Advanced"}
    for cls in children:
        if cls.bl_label != "Pins":             # Pins lays out buttons and the pin list, no settings
            assert "DEFAULT_CLOSED" in cls.bl_options, cls.bl_label
    # everything else the panel used to show is in Advanced, which takes its settings from one list
    assert set(ui.ADVANCED_SETTINGS) == {"device", "reaction_from_model", "reaction_strength", "guidance",
                                         "contact_guidance", "contact_threshold", "key_falloff", "relocation_speed",
                                         "long_clips", "plan_steps", "steps"}
    assert not set(ui.ADVANCED_SETTINGS) & set(shown)
    assert set(model_bridge.ADVANCED_OVERRIDES) <= set(ui.ADVANCED_SETTINGS)
