"""Feet and shoulders through the Blender bake (real bpy): Mixamo and Rigify rigs.

The starter at the add-on's defaults reacts to a held-out Character Creator walk (real mocap,
cmu_single/bvh/002_02.bvh); as the add-on does, the model-space result is fitted to the reactor
rig's rest joints (the pipeline's fit) and baked into a new action (`bake.bake_reaction`). The
baked rig, read back from the evaluated scene, must keep what the model-space motion does beside
the actor's own walk baked onto the same rig: planted feet on the floor, the rig's own shoulder
height, the arm directions and a pelvis turned with the shoulders.
"""
from __future__ import annotations

import dataclasses

import bpy
import numpy as np
import pytest

import rigs
from model_core.research import retarget_quality as rq
from model_core.skeleton import preset
from remos_blender import bake, scene_io
from remos_blender.rig_mapping import resolve_mapping

CMU = preset("cmu")
SECONDS = 2.4


@pytest.fixture(scope="module")
def motions(cmu_single_dir, tmp_path_factory):
    """(actor, model space) joints (F, J, 3) model space at the walk's fps, and that fps."""
    from model_core.checkpoint import load_checkpoint
    from model_core.cli import generate
    from model_core.pipeline import ReactionRequest
    from model_core.settings import STARTER, GenerationSettings, make_pipeline

    source = cmu_single_dir / "bvh" / "002_02.bvh"
    if not source.exists():
        pytest.skip(f"{source} not found (../shared/data is absent)")
    walk = rq.trimmed_bvh(source, tmp_path_factory.mktemp("cc") / source.name, SECONDS)
    clip = generate.read_clip(walk, None, "actor", skeleton=CMU, report=False)
    actor = clip.pick(CMU)
    model = load_checkpoint(STARTER)
    pipe = make_pipeline(model, GenerationSettings(seed=0))
    reactor = pipe.run(ReactionRequest(actor, clip.fps)).run_to_end()[0]
    return actor, reactor, float(clip.fps)


def _rest_joints(obj, mapping) -> np.ndarray:
    """(J, 3) model-space joints of the rig in its rest pose (what the add-on fits to)."""
    obj.data.pose_position = "REST"
    try:
        rest = scene_io.read_joint_tracks(bpy.context, obj, mapping, CMU, 1, 1)[0]
    finally:
        obj.data.pose_position = "POSE"
    return scene_io.to_model_space(rest, bpy.context.scene)


def _baked(obj, mapping, joints: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(fitted, baked): model-space joints fitted to the rig (the pipeline's fit to the reactor's
    rest joints), baked into a new action, and the rig's joints read back from the scene."""
    from model_core.rig.fit import fit_to_rig

    fitted = fit_to_rig(joints, _rest_joints(obj, mapping), CMU)
    action = bake.bake_reaction(obj, scene_io.from_model_space(fitted, bpy.context.scene), mapping, CMU, 1, name)
    bake.assign_result(obj, action)
    back = scene_io.read_joint_tracks(bpy.context, obj, mapping, CMU, 1, len(joints))
    return fitted, scene_io.to_model_space(back, bpy.context.scene)


@pytest.fixture(params=["mixamo", "rigify"])
def rows(request, scene, motions):
    """(actor's row, model space's row, baked reactor's row) on one rig."""
    actor, reactor, fps = motions
    scene.frame_start, scene.frame_end = 1, len(actor)
    obj = rigs.build_mixamo_rig("Reactor") if request.param == "mixamo" else rigs.build_rigify_rig("Reactor")
    mapping = resolve_mapping(obj, CMU)
    _, actor_rig = _baked(obj, mapping, actor, "actor on the rig")
    fitted, reactor_rig = _baked(obj, mapping, reactor, "reactor")
    own = rq.motion_row(actor_rig, actor, actor_rig, CMU, fps)
    model = rq.motion_row(reactor, reactor, actor_rig, CMU, fps)
    rig = rq.motion_row(reactor_rig, reactor, actor_rig, CMU, fps)
    body = CMU.indices(["LeftUpLeg", "RightUpLeg", "LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase",
                        "LeftArm", "RightArm", "LeftHand", "RightHand"])
    rig["landing"] = np.linalg.norm(reactor_rig[:, body] - fitted[:, body], axis=-1)
    return request.param, own, model, rig


def test_baked_feet_stay_planted_on_the_floor(rows):
    """Lowest foot on the floor of the actor's own walk on the same rig, planted as often as in model
    space (with the model's hip directions on the rig's lengths: Mixamo +5.4 cm and 73% against
    94%, Rigify +6.4 cm and 63%)."""
    name, own, model, rig = rows
    limit = max(100 * rq.FLOOR_TOLERANCE, rq.FLOOR_ACTOR_FACTOR * own["floor"])
    assert -100 * rq.FLOOR_TOLERANCE <= rig["floor"] <= limit, (name, rig["floor"], limit)
    assert rig["contact"] >= rq.CONTACT_FACTOR * model["contact"], (name, rig["contact"], model["contact"])


def test_baked_hips_and_shoulders_are_the_rigs_own(rows):
    """The baked rig puts its hips, feet, shoulders and hands where the fit asked, within the tilt
    between the girdle's own frame (the fit) and the spine bone's (the bake): Rigify's thighs 2.3 cm,
    Mixamo's shoulders 1.3 cm (with the model's hip and clavicle directions on the rig's lengths
    the hips go where the rig's pelvis cannot: 12-13 cm off in the median), the head stays over the
    shoulders as in the actor's own walk on the rig, and the arms point along the model's."""
    name, own, _model, rig = rows
    landing = rig["landing"]
    assert np.median(landing) < 0.03 and np.percentile(landing, 95) < 0.05, (
        name, float(np.median(landing)), float(np.percentile(landing, 95)))
    assert rig["head"] >= rq.HEAD_FACTOR * own["head"], (name, rig["head"], own["head"])
    assert rig["arm_median"] <= rq.ARM_DEGREES, (name, rig["arm_median"])


def test_baked_pelvis_turns_with_the_shoulders(rows):
    """Hip line and shoulder line within a real body's turn (with the model's narrow, crossing
    shoulder line taken as the chest's: 73 degrees)."""
    name, own, _model, rig = rows
    assert rq.YAW_RANGE[0] <= rig["yaw"] <= rq.YAW_RANGE[1], (name, rig["yaw"], own["yaw"])
