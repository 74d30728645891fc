"""The operators with the real bpy and a real (random-weight) checkpoint: results, pins,
in-betweening, cancel, undo and every error a user can run into."""
from __future__ import annotations

import sys

import bpy
import numpy as np
import pytest
import rigs

from model_core.skeleton import preset
from remos_blender import anim_compat, jobs, model_bridge, rig_mapping, torch_env

F0, F1 = 1, 24


# ---- helpers ----------------------------------------------------------------------------------
def _actor(scene, build=rigs.build_cmu_rig, name="Actor"):
    obj = build(name)
    rigs.key_actor_motion(obj, range(F0, F1 + 1))
    scene.remos.actor = obj
    return obj


def _pair(scene, build=rigs.build_cmu_rig):
    actor = _actor(scene, build)
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    return actor, scene.remos.reactor


def _curves(obj, action) -> dict:
    out = {}
    for fc in anim_compat.fcurves_for(action, obj):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[(fc.data_path, fc.array_index)] = co
    return out


def _rotation_path(obj, bone: str) -> tuple[str, int]:
    """(data path, channel count) of the rotation curves a bake writes for the bone's mode."""
    mode = obj.pose.bones[bone].rotation_mode
    prop, n = {"QUATERNION": ("rotation_quaternion", 4),
               "AXIS_ANGLE": ("rotation_axis_angle", 4)}.get(mode, ("rotation_euler", 3))
    return f'pose.bones["{bone}"].{prop}', n


def _snapshot() -> dict:
    """Every action's curves (for every object using it), assignments, frame."""
    snap = {"frame": bpy.context.scene.frame_current, "actions": sorted(a.name for a in bpy.data.actions)}
    for obj in bpy.data.objects:
        ad = obj.animation_data
        action = ad.action if ad else None
        snap[obj.name] = (action.name if action else None,
                          _curves(obj, action) if action else {},
                          [pb.rotation_mode for pb in obj.pose.bones] if obj.pose else [])
    return snap


def _same(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, tuple):
            if x[0] != y[0] or x[2] != y[2] or x[1].keys() != y[1].keys():
                return False
            if any(not np.array_equal(x[1][k], y[1][k]) for k in x[1]):
                return False
        elif x != y:
            return False
    return True


def _bone_heads(obj, bone: str, frames, tail=False) -> np.ndarray:
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        pb = ev.pose.bones[bone]
        out.append(np.array(ev.matrix_world @ (pb.tail if tail else pb.head)))
    return np.array(out)


def _joints(obj, frames) -> np.ndarray:
    """All model joints of obj as the scene evaluates them."""
    from remos_blender import scene_io
    skel = preset("cmu")
    mapping = rig_mapping.resolve_mapping(obj, skel)
    return np.concatenate([scene_io.read_joint_tracks(bpy.context, obj, mapping, skel, f, f)
                           for f in frames])


# ---- generation ---------------------------------------------------------------------------------
@pytest.mark.parametrize("build", [rigs.build_cmu_rig, rigs.build_mixamo_rig, rigs.build_rigify_rig],
                         ids=["cmu", "mixamo", "rigify"])
def test_generate_from_script_keys_every_mapped_bone(settings, scene, build):
    actor, reactor = _pair(scene, build)
    actor_before = _curves(actor, actor.animation_data.action)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}

    action = reactor.animation_data.action
    assert action.name == "ReMoS_seed42"
    assert settings.last_seed == 42 and settings.last_seconds > 0
    curves = _curves(reactor, action)
    mapping = rig_mapping.resolve_mapping(reactor, preset("cmu"))
    for bone in mapping.bone_joints():
        path, channels = _rotation_path(reactor, bone)
        for i in range(channels):
            co = curves[(path, i)]
            assert np.array_equal(co[0::2], np.arange(F0, F1 + 1, dtype=np.float32)), bone
            assert np.isfinite(co[1::2]).all()
    # the keys move the reactor (not a rest pose written everywhere)
    heads = _joints(reactor, [F0, F1])
    assert np.isfinite(heads).all() and np.abs(heads[0] - heads[1]).max() > 1e-3
    # the actor's action is untouched
    assert all(np.array_equal(v, _curves(actor, actor.animation_data.action)[k])
               for k, v in actor_before.items())


def test_previous_action_is_kept_and_not_edited(settings, scene):
    actor, reactor = _pair(scene)
    rigs.key_actor_motion(reactor, [F0, 12, F1])
    old = reactor.animation_data.action
    old_name, old_curves = old.name, _curves(reactor, old)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    old = bpy.data.actions[old_name]
    assert reactor.animation_data.action.name == "ReMoS_seed42"
    assert old.use_fake_user
    new_curves = _curves(reactor, old)
    assert new_curves.keys() == old_curves.keys()
    assert all(np.array_equal(old_curves[k], new_curves[k]) for k in old_curves)
    # generating again makes another action, the first one survives as it was
    first = _curves(reactor, reactor.animation_data.action)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    assert reactor.animation_data.action.name != "ReMoS_seed42"
    assert all(np.array_equal(v, _curves(reactor, bpy.data.actions["ReMoS_seed42"])[k])
               for k, v in first.items())


def test_variations_make_one_action_each_first_assigned(settings, scene):
    settings.variations, settings.seed = 2, 7
    _actor_obj, reactor = _pair(scene)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    first, second = bpy.data.actions["ReMoS_seed7"], bpy.data.actions["ReMoS_seed8"]
    assert reactor.animation_data.action == first
    assert first.use_fake_user and second.use_fake_user
    a, b = _curves(reactor, first), _curves(reactor, second)
    key = next(k for k in a if k[0].endswith(("rotation_quaternion", "rotation_euler")))
    assert not np.allclose(a[key], b[key])  # different samples
    assert settings.last_actions == "ReMoS_seed7, ReMoS_seed8"
    # the second variation's name is its seed: generating that seed alone repeats it
    settings.variations, settings.seed = 1, 8
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    again = _curves(reactor, reactor.animation_data.action)
    # (float32 batch noise, ~1e-7 m in the model's output, shows up as ~1e-4 in quaternions; the
    # cleanup keeps motion below 6 Hz as sampled, so what of it survives reaches ~3e-3 rad in a
    # leg's Euler angles, 0.15 degrees; another seed differs by tenths of a radian)
    bad = {k: float(np.abs(b[k] - again[k]).max()) for k in b if not np.allclose(b[k], again[k], atol=5e-3)}
    assert not bad, bad


def test_same_seed_repeats_the_result(settings, scene):
    _a, reactor = _pair(scene)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    first = _curves(reactor, reactor.animation_data.action)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    again = _curves(reactor, reactor.animation_data.action)
    assert all(np.allclose(first[k], again[k], atol=1e-5) for k in first)


def test_scene_fps_other_than_model_fps(settings, scene):
    scene.render.fps = 24
    _a, reactor = _pair(scene)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    curves = _curves(reactor, reactor.animation_data.action)
    co = curves[(_rotation_path(reactor, "Hips")[0], 0)]
    assert np.array_equal(co[0::2], np.arange(F0, F1 + 1, dtype=np.float32))


def test_custom_frame_range(settings, scene):
    settings.frame_range, settings.frame_start, settings.frame_end = "CUSTOM", 5, 14
    _a, reactor = _pair(scene)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    co = _curves(reactor, reactor.animation_data.action)[(_rotation_path(reactor, "Hips")[0], 0)]
    assert np.array_equal(co[0::2], np.arange(5, 15, dtype=np.float32))


def test_frame_range_defaults_to_the_actors_animation(settings, scene):
    """A BVH import leaves the scene at 1-250 for a shorter clip: the actor's keys decide, not the scene."""
    scene.frame_start, scene.frame_end = 1, 250
    actor, reactor = _pair(scene)
    assert settings.frame_range == "ACTOR"
    assert model_bridge.frame_range(scene) == (F0, F1)
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    co = _curves(reactor, reactor.animation_data.action)[(_rotation_path(reactor, "Hips")[0], 0)]
    assert np.array_equal(co[0::2], np.arange(F0, F1 + 1, dtype=np.float32))
    # the action moved into an NLA strip starting at frame 30: the strip's frames
    action = actor.animation_data.action
    actor.animation_data.action = None
    actor.animation_data.nla_tracks.new().strips.new("walk", 30, action)
    assert model_bridge.frame_range(scene) == (30, 30 + F1 - F0)
    settings.frame_range = "SCENE"
    assert model_bridge.frame_range(scene) == (1, 250)


def test_error_actor_without_animation(settings, scene):
    actor = rigs.build_cmu_rig("Still")
    settings.actor = actor
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    _expect_error(settings, "'Still' has no animation.*Scene range or Custom")


# ---- pins and in-betweening ---------------------------------------------------------------------
def _select_only(obj, names) -> None:
    for pb in obj.pose.bones:
        if hasattr(pb, "select"):   # 5.0: selection lives on the pose bone
            pb.select = pb.name in names
        else:                       # 4.x: on the bone
            pb.bone.select = pb.name in names


def test_pin_unpin_clear(settings, scene):
    _a, reactor = _pair(scene)
    _select_only(reactor, {"RightHand", "LeftHand"})
    assert bpy.ops.remos.pin_selected() == {"FINISHED"}
    assert sorted(p.bone for p in settings.pins) == ["LeftHand", "RightHand"]
    assert bpy.ops.remos.pin_selected() == {"FINISHED"}  # no duplicates
    assert len(settings.pins) == 2
    _select_only(reactor, {"LeftHand"})
    assert bpy.ops.remos.unpin_selected() == {"FINISHED"}
    assert [p.bone for p in settings.pins] == ["RightHand"]
    assert bpy.ops.remos.clear_pins() == {"FINISHED"}
    assert len(settings.pins) == 0
    _select_only(reactor, set())
    with pytest.raises(RuntimeError, match="no bones of the reactor"):
        bpy.ops.remos.pin_selected()


RIGS = pytest.mark.parametrize("build", [rigs.build_cmu_rig, rigs.build_mixamo_rig,
                                          rigs.build_rigify_rig], ids=["cmu", "mixamo", "rigify"])


@RIGS
def test_pinned_wrist_stays_on_its_target(settings, scene, build):
    _a, reactor = _pair(scene, build)
    rigs.key_actor_motion(reactor, range(F0, F1 + 1))  # the reactor's current animation
    frames = range(F0, F1 + 1)
    wrist = rig_mapping.resolve_mapping(reactor, preset("cmu")).joint_to_bone["RightHand"]
    foot = rig_mapping.resolve_mapping(reactor, preset("cmu")).joint_to_bone["LeftFoot"]
    target = _bone_heads(reactor, wrist, frames)
    _select_only(reactor, {wrist})
    assert bpy.ops.remos.pin_selected() == {"FINISHED"}
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
    assert reactor.animation_data.action.name == "ReMoS_seed42"
    got = _bone_heads(reactor, wrist, frames)
    err = np.linalg.norm(got - target, axis=1)
    assert err.max() < 0.01, f"pinned wrist off by up to {err.max() * 100:.2f} cm"
    # an unpinned joint is free (the model moved it away from the old animation)
    free = np.linalg.norm(_bone_heads(reactor, foot, frames) - _old_heads(reactor, foot), axis=1)
    assert free.max() > 0.01


def _old_heads(reactor, bone):
    previous = next(a for a in bpy.data.actions if a.use_fake_user and not a.name.startswith("ReMoS"))
    current = reactor.animation_data.action
    anim_compat.assign_action(reactor, previous)
    try:
        return _bone_heads(reactor, bone, range(F0, F1 + 1))
    finally:
        anim_compat.assign_action(reactor, current)


@RIGS
def test_inbetween_hits_the_keyed_poses(settings, scene, build):
    _a, reactor = _pair(scene, build)
    keyed = [F0, 10, F1]
    rigs.key_actor_motion(reactor, keyed)
    poses = _joints(reactor, keyed)
    assert bpy.ops.remos.inbetween_keyed() == {"FINISHED"}
    assert reactor.animation_data.action.name == "ReMoS_seed42"
    got = _joints(reactor, keyed)
    skel = preset("cmu")
    exact = rig_mapping.resolve_mapping(reactor, skel).joint_to_bone
    err = np.linalg.norm(got - poses, axis=-1)
    body = [j for j, n in enumerate(skel.joint_names) if n in exact and n in skel.body_names]
    assert err[:, body].max() < 0.01, f"keyed body poses missed by up to {err[:, body].max() * 100:.2f} cm"
    # finger chains are baked from the model's coarse hand joints (index and thumb directions)
    hand = [j for j, n in enumerate(skel.joint_names) if n in exact and n in skel.hand_names]
    assert err[:, hand].max() < 0.05, f"keyed hand joints missed by up to {err[:, hand].max() * 100:.2f} cm"
    # frames between the keys are new: all frames are keyed on the new action
    hips = rig_mapping.resolve_mapping(reactor, preset("cmu")).joint_to_bone["Hips"]
    co = _curves(reactor, reactor.animation_data.action)[(_rotation_path(reactor, hips)[0], 0)]
    assert len(co) // 2 == F1 - F0 + 1


def test_inbetween_without_keys_says_what_to_do(settings, scene):
    _pair(scene)
    with pytest.raises(RuntimeError, match="no keyed frames"):
        bpy.ops.remos.inbetween_keyed()


# ---- the modal job: cancel, tick bound ----------------------------------------------------------
def _job(scene, **kw) -> jobs.GenerationJob:
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    return jobs.GenerationJob(plan, **kw).start()


def test_cancel_leaves_the_scene_unchanged(settings, scene):
    settings.steps = 20
    _a, reactor = _pair(scene)
    rigs.key_actor_motion(reactor, [F0, F1])
    scene.frame_set(7)
    before = _snapshot()
    job = _job(scene)
    for _ in range(3):
        assert not job.tick()
    assert 0 < job.fraction < 1 and "Esc" in job.message()
    job.cancel()
    assert job.result is None and not job.tick()
    assert _same(before, _snapshot())
    assert scene.frame_current == 7


def test_tick_advances_a_bounded_number_of_steps(settings, scene):
    settings.steps = 10
    _pair(scene)
    job = _job(scene, budget_s=60.0, max_steps_per_tick=3)
    seen = []
    while not job.tick():
        seen.append(job.steps_done)
    steps = np.diff([0] + seen)
    assert steps.max() <= 3 and steps.min() >= 1
    assert job.steps_done == job._run.total == 2 * 10  # body and hand stages, one window
    # a zero budget still makes progress, one step per tick
    job = _job(scene, budget_s=0.0, max_steps_per_tick=5)
    job.tick(); job.tick()
    assert job.steps_done == 2
    job.cancel()


def test_job_finish_bakes_like_the_operator(settings, scene):
    _a, reactor = _pair(scene)
    job = _job(scene)
    job.run_to_end()
    actions = job.finish(bpy.context)
    assert [a.name for a in actions] == ["ReMoS_seed42"]
    assert reactor.animation_data.action == actions[0]


# ---- undo ---------------------------------------------------------------------------------------
def test_undo_restores_the_previous_action(settings, scene):
    _a, reactor = _pair(scene)
    rigs.key_actor_motion(reactor, [F0, F1])
    old_name = reactor.animation_data.action.name
    old_curves = _curves(reactor, reactor.animation_data.action)
    bpy.ops.ed.undo_push(message="before generation")
    # undo=True: the call pushes the operator's own undo step, as a click in the UI does
    assert bpy.ops.remos.generate_reaction("EXEC_DEFAULT", True) == {"FINISHED"}
    assert bpy.data.objects["Actor_reactor"].animation_data.action.name == "ReMoS_seed42"
    assert bpy.ops.ed.undo() == {"FINISHED"}   # one step back undoes the whole generation
    reactor = bpy.data.objects["Actor_reactor"]  # undo reloads the data: fetch again
    assert reactor.animation_data.action.name == old_name
    assert "ReMoS_seed42" not in bpy.data.actions
    restored = _curves(reactor, reactor.animation_data.action)
    assert all(np.array_equal(old_curves[k], restored[k]) for k in old_curves)
    assert all(pb.rotation_mode == "ZXY" for pb in reactor.pose.bones)  # bake's mode change undone
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert bpy.data.objects["Actor_reactor"].animation_data.action.name == "ReMoS_seed42"


# ---- reactor and mapping ------------------------------------------------------------------------
def test_create_reactor_faces_the_actor_in_front_without_animation(settings, scene):
    actor = _actor(scene)
    assert bpy.ops.remos.create_reactor(distance=1.5) == {"FINISHED"}
    reactor = scene.remos.reactor
    assert reactor is not None and reactor != actor and reactor.type == "ARMATURE"
    assert reactor.data != actor.data
    assert reactor.animation_data is None or reactor.animation_data.action is None
    scene.frame_set(F0)
    bpy.context.view_layer.update()
    offset = reactor.matrix_world.translation - actor.matrix_world.translation
    assert abs(offset.length - 1.5) < 1e-4 and offset.y < -1.4  # in front: actors face -Y
    facing = -reactor.matrix_world.to_3x3().col[1]  # a rig's front is its local -Y
    assert facing.y > 0.99  # the actor faces -Y; the reactor, standing there, faces back
    assert all(tuple(pb.rotation_quaternion) == (1, 0, 0, 0) and tuple(pb.location) == (0, 0, 0)
               for pb in reactor.pose.bones)


def test_detect_mapping_lists_joints_and_overrides(settings, scene):
    actor = _actor(scene, rigs.build_mixamo_rig)
    assert bpy.ops.remos.detect_mapping(target="ACTOR") == {"FINISHED"}
    assert settings.actor_preset.startswith("mixamo")
    rows = {r.joint: r for r in settings.mapping_rows}
    assert list(rows) == list(preset("cmu").joint_names)
    assert rows["Hips"].bone == "mixamorig:Hips" and rows["Hips"].required
    assert settings.mapping_message.startswith("Complete")
    rows["Head"].bone = "mixamorig:Neck"   # an edit in the list is an override on the rig
    assert rig_mapping.resolve_mapping(actor, preset("cmu")).joint_to_bone["Head"] == "mixamorig:Neck"
    assert bpy.ops.remos.detect_mapping(reset=True) == {"FINISHED"}
    assert rig_mapping.resolve_mapping(actor, preset("cmu")).joint_to_bone["Head"] == "mixamorig:Head"


def test_detect_mapping_shows_missing_required_joints(settings, scene):
    arm = bpy.data.objects.new("Odd", bpy.data.armatures.new("Odd"))
    scene.collection.objects.link(arm)
    settings.actor = arm
    assert bpy.ops.remos.detect_mapping(target="ACTOR") == {"FINISHED"}
    assert settings.mapping_message.startswith("Missing required") and "Hips" in settings.mapping_message
    assert all(r.missing for r in settings.mapping_rows)


# ---- errors: clear message, CANCELLED, nothing written ----------------------------------------
def _expect_error(settings, match: str, op=None) -> None:
    before = _snapshot()
    with pytest.raises(RuntimeError, match=match):
        (op or bpy.ops.remos.generate_reaction)()
    assert settings.status.startswith("Error")
    assert _same(before, _snapshot())


def test_error_no_actor(settings, scene):
    _expect_error(settings, "no actor is set")


def test_error_actor_not_an_armature(settings, scene):
    empty = bpy.data.objects.new("Prop", None)
    scene.collection.objects.link(empty)
    settings.actor = empty  # scripts can bypass the picker's armature filter
    _expect_error(settings, "'Prop' is a empty, not an armature")


def test_error_reactor_missing(settings, scene):
    _actor(scene)
    _expect_error(settings, "no reactor is set.*Create reactor")


def test_error_unmapped_required_joints_names_them(settings, scene):
    _actor(scene)
    odd = bpy.data.objects.new("Odd", bpy.data.armatures.new("Odd"))
    scene.collection.objects.link(odd)
    bpy.context.view_layer.objects.active = odd
    bpy.ops.object.mode_set(mode="EDIT")
    b = odd.data.edit_bones.new("Root")
    b.tail = (0, 0, 1)
    bpy.ops.object.mode_set(mode="OBJECT")
    settings.reactor = odd
    _expect_error(settings, "reactor 'Odd'.*required joint.*Hips.*LeftUpLeg")


def test_error_empty_frame_range(settings, scene):
    _pair(scene)
    settings.frame_range, settings.frame_start, settings.frame_end = "CUSTOM", 10, 5
    _expect_error(settings, "frame range 10-5 is empty")


def test_error_missing_checkpoint(settings, scene, tmp_path):
    _pair(scene)
    settings.checkpoint = str(tmp_path / "nowhere.pt")
    _expect_error(settings, "nowhere.pt does not exist")


def test_error_corrupt_checkpoint(settings, scene, tmp_path):
    _pair(scene)
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"PK\x03\x04 definitely not a checkpoint" * 10)
    settings.checkpoint = str(bad)
    _expect_error(settings, "corrupt.pt")


def test_error_torch_not_importable(settings, scene, monkeypatch):
    _pair(scene)
    monkeypatch.setitem(sys.modules, "torch", None)
    torch_env.forget()
    try:
        _expect_error(settings, "PyTorch cannot be imported.*Install PyTorch")
    finally:
        monkeypatch.undo()
        torch_env.forget()


def test_error_unavailable_device(settings, scene):
    _pair(scene)
    import torch
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    settings.device = "CUDA"
    _expect_error(settings, "CUDA is not available.*Auto or CPU")


def test_cpu_threads_apply_during_a_run_and_are_restored(settings, scene):
    import torch

    from remos_blender import preferences
    _pair(scene)
    prefs = preferences.addon_prefs()
    before = torch.get_num_threads()
    wanted = 2 if before != 2 else 1
    prefs.cpu_threads = wanted
    try:
        job = _job(scene)
        assert torch.get_num_threads() == wanted
        job.tick()
        job.cancel()
        assert torch.get_num_threads() == before
        assert bpy.ops.remos.generate_reaction() == {"FINISHED"}
        assert torch.get_num_threads() == before
    finally:
        prefs.cpu_threads = 0


def test_invoke_without_a_window_runs_to_the_end(settings, scene):
    _a, reactor = _pair(scene)
    assert bpy.app.background
    assert bpy.ops.remos.generate_reaction("INVOKE_DEFAULT") == {"FINISHED"}
    assert reactor.animation_data.action.name == "ReMoS_seed42"


def test_empty_checkpoint_setting_uses_the_installed_default(settings, scene):
    _pair(scene)
    settings.checkpoint = ""
    default = model_bridge.default_checkpoint()
    if default is None:
        _expect_error(settings, "no checkpoint is installed")
    else:
        assert model_bridge.checkpoint_path("") == default
        assert default in model_bridge.installed_checkpoints()
        assert bpy.ops.remos.generate_reaction() == {"FINISHED"}


def test_a_running_job_blocks_a_second_generation_until_it_ends(settings, scene):
    from remos_blender import operators
    _pair(scene)
    operators._active_job = job = _job(scene)
    try:
        assert not bpy.ops.remos.generate_reaction.poll()
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)  # load drops the job
        assert operators._active_job is None and job.cancelled
    finally:
        operators._active_job = None


def test_checkpoint_summary_and_load(settings, scene, random_checkpoint, tmp_path):
    assert model_bridge.checkpoint_summary(random_checkpoint) == "cmu, 30 fps, window 32"
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not torch")
    assert model_bridge.checkpoint_summary(bad).startswith("unusable")
    # the panel names the reaction strength a model stores, or that it has none to use
    assert model_bridge.stored_reaction_strength(random_checkpoint) == "not used by this model"
    assert model_bridge.stored_reaction_strength(bad) == ""
    starter = model_bridge.default_checkpoint()
    if starter is not None and starter.name == "remos_cmu_starter.pt":
        assert model_bridge.stored_reaction_strength(starter) == "0.5, hands 1"
    assert bpy.ops.remos.load_checkpoint() == {"FINISHED"}
    assert model_bridge.cached_model_info(random_checkpoint) == "cmu, 31 joints, 30 fps, window 32"
    # loading is cached: the same object comes back until the file changes
    first = model_bridge.load_model(random_checkpoint, "cpu")
    assert model_bridge.load_model(random_checkpoint, "cpu") is first
    import os
    st = random_checkpoint.stat()
    os.utime(random_checkpoint, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert model_bridge.load_model(random_checkpoint, "cpu") is not first  # a new file: reloaded


def test_picking_rigs_detects_their_presets_and_lists_the_mapping(settings, scene):
    actor = rigs.build_rigify_rig("Rigify")
    settings.actor = actor
    assert settings.actor_preset.startswith("rigify")
    assert settings.mapping_rows[0].joint == "Hips" and settings.mapping_rows[0].bone
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    assert settings.reactor_preset.startswith("rigify")
    settings.mapping_target = "REACTOR"
    hips = next(r for r in settings.mapping_rows if r.joint == "Hips")
    assert hips.bone in settings.reactor.data.bones
