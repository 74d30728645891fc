"""Add-on faults with the real bpy: each is reported in the status line and as an operator error
(never a bare traceback), and a hash of ALL animation data (every action's F-curves and keys,
every object's transforms, assignments, pose and custom properties) is byte-identical afterwards.
A reactor renamed mid-run, while another rig takes its old name, still gets the result."""
from __future__ import annotations

import hashlib
import math
from pathlib import Path

import bpy
import numpy as np
import pytest
import rigs
import torch

from remos_blender import jobs, model_bridge

F0, F1 = 1, 24


def _fcurves(action):
    """Every F-curve of an action, slotted (4.4+: layers/strips/channelbags) or legacy."""
    if hasattr(action, "layers"):
        for layer in action.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", ()):
                    yield from bag.fcurves
    if hasattr(action, "fcurves"):  # before 5.0 the legacy list may also hold curves
        yield from action.fcurves


def _props(idblock) -> list:
    out = []
    for key in sorted(idblock.keys()):
        value = idblock[key]
        out.append((key, repr(value.to_dict() if hasattr(value, "to_dict") else
                              (list(value) if hasattr(value, "__len__") and not isinstance(value, str) else value))))
    return out


def _floats(seq, attr: str, width: int) -> bytes:
    values = np.empty(width * len(seq), dtype=np.float32)
    seq.foreach_get(attr, values)
    return values.tobytes()


def animation_hash() -> str:
    """sha256 over all actions, their curves and keys, and every object's animation state."""
    h = hashlib.sha256()
    for action in sorted(bpy.data.actions, key=lambda a: a.name):
        h.update(f"action {action.name} fake={action.use_fake_user} {_props(action)}".encode())
        for slot in getattr(action, "slots", ()):
            h.update(f"slot {slot.identifier}".encode())
        for fc in sorted(_fcurves(action), key=lambda c: (c.data_path, c.array_index)):
            keys = fc.keyframe_points
            h.update(f"{fc.data_path}[{fc.array_index}] {len(keys)} {fc.extrapolation}".encode())
            for attr in ("co", "handle_left", "handle_right"):
                h.update(_floats(keys, attr, 2))
            h.update(repr([(k.interpolation, k.handle_left_type, k.handle_right_type) for k in keys]).encode())
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        ad = obj.animation_data
        slot = getattr(ad, "action_slot", None) if ad else None
        h.update(f"object {obj.name} {obj.type} action={ad.action.name if ad and ad.action else None} "
                 f"slot={slot.identifier if slot else None} {_props(obj)}".encode())
        h.update(np.array(obj.matrix_basis, dtype=np.float64).tobytes())
        if obj.pose:
            for pb in obj.pose.bones:
                h.update(f"{pb.name} {pb.rotation_mode} {_props(pb)}".encode())
                for attr in ("location", "rotation_quaternion", "rotation_euler", "rotation_axis_angle", "scale"):
                    h.update(np.array(getattr(pb, attr), dtype=np.float64).tobytes())
    scene = bpy.context.scene
    h.update(f"frame {scene.frame_current} {scene.frame_subframe}".encode())
    return h.hexdigest()


def _pair(scene, settings):
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, range(F0, F1 + 1))
    settings.actor = actor
    assert bpy.ops.remos.create_reactor() == {"FINISHED"}
    reactor = settings.reactor
    rigs.key_actor_motion(reactor, [F0, F1])    # an earlier action the user keeps
    assert any(True for _ in _fcurves(reactor.animation_data.action)), "the hash would not see the keys"
    return actor, reactor


def _checkpoint(random_checkpoint, tmp_path, name: str, edit):
    payload = torch.load(random_checkpoint, map_location="cpu", weights_only=True)
    edit(payload)
    path = tmp_path / name
    torch.save(payload, path)
    return path


def _fails_cleanly(settings, *needles: str, op=None) -> str:
    """The operator refuses with one line (status + report) and changes no animation data."""
    scene = bpy.context.scene
    scene.frame_set(scene.frame_current)   # pose values as the animation puts them (keying left others)
    before = animation_hash()
    with pytest.raises(RuntimeError) as info:   # bpy.ops raises the operator's ERROR report
        (op or bpy.ops.remos.generate_reaction)()
    message = str(info.value)
    assert "Traceback" not in message, message
    assert settings.status.startswith("Error: "), settings.status
    assert "\n" not in settings.status.strip(), settings.status
    for needle in needles:
        assert needle in settings.status, (needle, settings.status)
    assert animation_hash() == before, "a failed generation changed animation data"
    return settings.status


@pytest.mark.parametrize("fps", [0.0, float("nan")], ids=["fps0", "fpsnan"])
def test_checkpoint_with_bad_fps_is_reported(fps, settings, scene, random_checkpoint, tmp_path):
    _pair(scene, settings)
    settings.checkpoint = str(_checkpoint(random_checkpoint, tmp_path, "bad_fps.pt",
                                          lambda p: p.__setitem__("fps", fps)))
    _fails_cleanly(settings, "bad_fps.pt", "fps")
    assert model_bridge.checkpoint_summary(Path(settings.checkpoint)).startswith("unusable")


def test_mapping_property_that_is_a_number_is_reported(settings, scene):
    _actor, reactor = _pair(scene, settings)
    reactor["remos_mapping"] = 42
    _fails_cleanly(settings, "remos_mapping", "clear the overrides")
    assert reactor["remos_mapping"] == 42      # the user's property is left as it was
    # the mapping review list says so too, instead of raising
    assert bpy.ops.remos.detect_mapping(target="REACTOR") == {"FINISHED"}
    assert "remos_mapping" in settings.mapping_message and len(settings.mapping_rows) == 0


def test_nan_guidance_setting_is_reported(settings, scene):
    _pair(scene, settings)
    settings.guidance = float("nan")
    assert math.isnan(settings.guidance)      # bpy lets a script store NaN past min=0
    _fails_cleanly(settings, "guidance", "finite")


def test_non_finite_result_names_the_stage_in_scene_frames(settings, scene, random_checkpoint, tmp_path):
    def overflow(payload):
        for name, value in payload["state_dict"].items():
            if name.startswith("body.") and value.is_floating_point() and value.ndim == 2:
                value.mul_(1e30)
    _pair(scene, settings)
    settings.checkpoint = str(_checkpoint(random_checkpoint, tmp_path, "overflow.pt", overflow))
    _fails_cleanly(settings, "body stage produced NaN or inf", "scene frame")


def test_renamed_reactor_gets_the_result_not_the_rig_with_its_old_name(settings, scene):
    _actor, reactor = _pair(scene, settings)
    other = rigs.build_cmu_rig("Other")
    rigs.key_actor_motion(other, [F0, F1])
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    job = jobs.GenerationJob(plan).start()
    job.tick()
    old_name = reactor.name
    reactor.name = "Reactor moved"
    other.name = old_name                      # another rig takes the reactor's old name mid-run
    other_action = other.animation_data.action.name
    job.run_to_end()
    before = animation_hash()
    actions = job.finish(bpy.context)
    assert animation_hash() != before           # the hash sees a bake
    assert reactor.animation_data.action == actions[0] and actions[0].name == "ReMoS_seed42"
    assert other.animation_data.action.name == other_action


def test_reactor_deleted_mid_run_is_reported_and_nothing_is_written(settings, scene):
    _actor, reactor = _pair(scene, settings)
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    job = jobs.GenerationJob(plan).start()
    job.run_to_end()
    name = reactor.name
    bpy.data.objects.remove(reactor)
    impostor = rigs.build_cmu_rig(name)        # a new rig under the deleted reactor's name
    before = animation_hash()
    with pytest.raises(model_bridge.GenerationError, match="deleted"):
        job.finish(bpy.context)
    assert animation_hash() == before
    assert impostor.animation_data is None or impostor.animation_data.action is None


# ---- nothing of a failed or cancelled generation stays in the file -----------------------------
def _prepared(settings, scene, pins=()):
    _actor, reactor = _pair(scene, settings)
    for bone in pins:
        settings.pins.add().bone = bone
    scene.frame_set(scene.frame_current)
    return reactor


def test_a_failure_during_pin_refinement_leaves_no_orphan_action(settings, scene, monkeypatch):
    """The refit after the first bake fails: the half-made action goes too (it was `ReMoS_seed42`)."""
    from model_core.rig import fit

    _prepared(settings, scene, pins=("LeftHand",))
    monkeypatch.setattr(model_bridge, "PIN_TOLERANCE_M", -1.0)    # every round refits

    def broken(*_args, **_kwargs):
        raise RuntimeError("injected refit failure")

    monkeypatch.setattr(fit, "refit_constrained", broken)
    actions_before = sorted(a.name for a in bpy.data.actions)
    with pytest.raises(RuntimeError):
        bpy.ops.remos.generate_reaction()
    assert sorted(a.name for a in bpy.data.actions) == actions_before, "an action of the failed run stayed"


def test_a_failure_at_the_final_assignment_keeps_the_users_fake_user_flag(settings, scene, monkeypatch):
    from remos_blender import bake

    reactor = _prepared(settings, scene)
    users_action = reactor.animation_data.action
    users_action.use_fake_user = False

    def broken(*_args, **_kwargs):
        raise RuntimeError("injected assignment failure")

    monkeypatch.setattr(bake, "assign_action", broken)
    _fails_cleanly(settings, "injected assignment failure")
    assert users_action.use_fake_user is False
    assert not any(a.name.startswith("ReMoS_seed") for a in bpy.data.actions)


def test_two_generations_at_once_give_torch_its_thread_count_back(settings, scene):
    """Two plans overlap (a modal run and a scripted one): whichever ends last, torch has the count
    it had before the first began (it was left at the second one's 1)."""
    from remos_blender import torch_env

    _prepared(settings, scene)
    before = torch.get_num_threads()
    start = 2 if torch_env.default_cpu_threads() != 2 else 1
    torch.set_num_threads(start)
    try:
        for order in ((0, 1), (1, 0)):
            plans = [model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene)) for _ in range(2)]
            assert torch.get_num_threads() == torch_env.default_cpu_threads() != start
            for k in order:
                plans[k].release()
            assert torch.get_num_threads() == start, order
            plans[0].release()          # a second release changes nothing
            assert torch.get_num_threads() == start
    finally:
        torch.set_num_threads(before)


def test_ctrl_c_during_a_scripted_generation_is_one_line(settings, scene, monkeypatch):
    """A real SIGINT while a script's generation samples: one error line, the scene and torch's
    thread count as they were."""
    import signal
    import sys

    _prepared(settings, scene)
    threads = torch.get_num_threads()
    # the Plan of the model_bridge module the registered operator calls (patched through this
    # file's import, the whole suite's run generated to the end unpatched)
    bridge = sys.modules[bpy.types.REMOS_OT_generate_reaction.__module__].model_bridge
    start = bridge.Plan.start

    def interrupted(plan):
        run = start(plan)
        signal.raise_signal(signal.SIGINT)   # on this thread: Python's handler raises KeyboardInterrupt here
        return run

    monkeypatch.setattr(bridge.Plan, "start", interrupted)
    # Python's own Ctrl+C handler, as a script has it (whatever an earlier test left installed)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        message = _fails_cleanly(settings, "interrupted")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert "Traceback" not in message and torch.get_num_threads() == threads
    assert not any(a.name.startswith("ReMoS_seed") for a in bpy.data.actions)


@pytest.mark.parametrize("overrides,needles", [
    ({"Hips": "Head", "Head": "Hips"}, ["no plausible body", "Hips"]),
    ({"LeftForeArm": "LeftArm"}, ["stands for", "LeftArm, LeftForeArm"]),
], ids=["hips-head-swapped", "one-bone-two-joints"])
def test_a_mapping_that_makes_no_body_is_refused_as_on_the_command_line(overrides, needles, settings, scene):
    import json

    _actor, reactor = _pair(scene, settings)
    reactor["remos_mapping"] = json.dumps(overrides)
    _fails_cleanly(settings, "reactor", *needles)
