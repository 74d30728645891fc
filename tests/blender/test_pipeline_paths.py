"""The CLI and the add-on run the same model_core pipeline: the same actor gives the same reactor
joints both ways, and at a 24 fps scene every frame of the result moves."""
from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
import rigs

from model_core.cli import generate
from model_core.motion.bvh import CMU_UNIT_M, BvhMotion, read_bvh, write_bvh
from model_core.skeleton import preset
from remos_blender import model_bridge, rig_mapping, scene_io


@pytest.mark.parametrize("plan_steps", [True, False])
def test_cli_and_addon_give_the_same_joints(settings, scene, cmu_pair_dir, random_checkpoint, tmp_path,
                                            plan_steps):
    """The real CMU actor (0.5 s after the calibration pose) as a BVH file through the CLI, and
    imported by Blender's own BVH importer through the add-on onto a copy of its rig; with the
    cleanup's planned steps (the default) and without (--set cleanup.steps=false / Plan steps off)."""
    full = read_bvh(cmu_pair_dir / "a.bvh")
    clip = tmp_path / "actor.bvh"
    write_bvh(clip, BvhMotion(full.skeleton, full.frame_time, full.motion[1:61]))
    args_list = ["--actor", str(clip), "--out", str(tmp_path / "r.bvh"), "--model", str(random_checkpoint),
                 "--quality", "best", "--set", "sampler.steps=1", "--seed", "5", "--device", "cpu"]
    no_steps = ["--set", "cleanup.steps=false"]
    args = generate.parser().parse_args(args_list + ([] if plan_steps else no_steps))
    cli, _actor, _skel = generate.reaction(args)

    bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=CMU_UNIT_M, frame_start=1, update_scene_fps=True,
                            update_scene_duration=True)
    settings.actor = bpy.context.active_object
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    settings.quality, settings.steps, settings.seed = "BEST", 1, 5   # the Advanced rest: the model's
    settings.frame_range = "ACTOR"   # the default: the imported action's 60 frames
    settings.plan_steps = plan_steps
    request = model_bridge.Request.from_scene(scene)
    assert request.settings.section_overrides("cleanup")["steps"] is plan_steps
    plan = model_bridge.prepare(bpy.context, request)
    # on the CPU the add-on runs few windows per network call, so a UI tick stays short
    assert plan.pipeline.sampler.config.window_batch == model_bridge.CPU_WINDOW_BATCH
    try:
        addon = plan.start().run_to_end()
    finally:
        plan.release()
    assert abs(plan.inputs.fps - full.fps) < 1e-3
    assert cli.shape == addon.shape == (1, 60, preset("cmu").num_joints, 3)
    gap = np.abs(cli - addon).max()
    print(f"\nCLI vs add-on: {gap:.2e} m at most")
    # the two run different window batches, so float32 noise differs; the cleanup's arm pace
    # (a random checkpoint's arms outrun it) carries that noise on to 1.1e-5 m (without it: 6.6e-6)
    assert gap <= 2e-5, f"the CLI and the add-on differ by {gap:.2e} m"
    other = generate.parser().parse_args(args_list + (no_steps if plan_steps else []))
    assert np.abs(generate.reaction(other)[0] - cli).max() > 1e-3   # the setting reaches the cleanup


def test_every_scene_frame_moves_at_24_fps(settings, scene):
    scene.render.fps, scene.frame_start, scene.frame_end = 24, 1, 100
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, [*range(1, 100, 3), 100])
    settings.actor = actor
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    reactor = settings.reactor
    skel = preset("cmu")
    joints = scene_io.read_joint_tracks(bpy.context, reactor, rig_mapping.resolve_mapping(reactor, skel), skel, 1, 100)
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(axis=-1)
    assert step.min() > 1e-4, f"scene frame {int(step.argmin()) + 2} holds the pose of the frame before"


def test_an_actor_imported_at_the_wrong_scale_is_refused(settings, scene, cmu_pair_dir, tmp_path):
    """A centimetre BVH imported at Blender's default Scale 1.0 is a ~130 m actor: refused, naming the fix,
    and nothing is written."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
    from bvh_variants import studio_bvh

    clip = tmp_path / "studio_cm.bvh"
    write_bvh(clip, studio_bvh(read_bvh(cmu_pair_dir / "a.bvh")))
    bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=1.0, update_scene_fps=True, update_scene_duration=True)
    settings.actor = bpy.context.active_object
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    actions = len(bpy.data.actions)
    with pytest.raises(RuntimeError, match=r"actor 'studio_cm': the actor is 1\d\d m tall.*units.*Scale 0.01"):
        bpy.ops.remos.generate_reaction()
    assert len(bpy.data.actions) == actions and settings.status.startswith("Error")


def test_the_reaction_strength_comes_from_the_model_unless_set(settings, scene, tmp_path):
    """By default the panel takes the reaction strengths stored with the checkpoint (the starter
    stores its calibrated 0.5, the hands 1); unticked, its own value for both stages. Guided runs call the network twice, so
    the CPU plan halves its windows per call."""
    import dataclasses

    import torch

    from model_core.checkpoint import save_checkpoint
    from model_core.config import load_config
    from model_core.model import ReMoS

    config = load_config("cpu")
    config = dataclasses.replace(config, model=dataclasses.replace(config.model, null_actor=True),
                                 sampler=dataclasses.replace(config.sampler, reaction_strength=0.5,
                                                             hand_reaction_strength=1.0))
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "guided.pt", ReMoS.from_config(config, preset("cmu"), fps=30.0, window=32))
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, range(1, 41))
    settings.actor, settings.checkpoint, settings.frame_range = actor, str(path), "ACTOR"
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    assert settings.reaction_from_model
    request = model_bridge.Request.from_scene(scene)
    assert request.settings.reaction_strength is None
    plan = model_bridge.prepare(bpy.context, request)
    try:
        cfg = plan.pipeline.sampler.config
        assert cfg.reaction_strength == pytest.approx(0.5) and cfg.stage_reaction_strength("hand") == 1.0
        assert cfg.window_batch == model_bridge.CPU_WINDOW_BATCH // 2
    finally:
        plan.release()
    # unticked, the panel's value is the whole reaction's: the hands' stored 1.0 gives way too
    settings.reaction_from_model, settings.reaction_strength = False, 0.75
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    try:
        assert plan.pipeline.sampler.config.stage_reaction_strength("hand") == pytest.approx(0.75)
    finally:
        plan.release()
    settings.reaction_strength = 1.0
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    try:
        assert plan.pipeline.sampler.config.reaction_strength == 1.0
        assert plan.pipeline.sampler.config.window_batch == model_bridge.CPU_WINDOW_BATCH
    finally:
        plan.release()
