"""Reading joints from the evaluated scene and baking them back, with real bpy and rigs built in
code (CMU/BVH names, Mixamo as an FBX import, Rigify DEF-), plus the real CMU BVH take."""
from __future__ import annotations

import bpy
import numpy as np
import pytest
from mathutils import Euler, Quaternion

import rigs
from model_core.rotations import EULER_ORDERS, quaternion_to_axis_angle, quaternion_to_euler
from model_core.skeleton import preset
from remos_blender import anim_compat, bake, scene_io
from remos_blender.rig_mapping import MappingError, RigMapping, resolve_mapping

CMU = preset("cmu")
F0, F1 = 1, 40

# model bones whose direction any rig reproduces (branch offsets hip/shoulder depend on proportions)
SEGMENTS = [("Hips", "Spine"), ("Spine", "Spine1"), ("Spine1", "Head")]
for _s in ("Left", "Right"):
    SEGMENTS += [(_s + "UpLeg", _s + "Leg"), (_s + "Leg", _s + "Foot"), (_s + "Foot", _s + "ToeBase"),
                 (_s + "Arm", _s + "ForeArm"), (_s + "ForeArm", _s + "Hand"),
                 (_s + "Hand", _s + "HandIndex1"), (_s + "HandIndex1", _s + "HandIndex1End"),
                 (_s + "Hand", _s[0] + "ThumbEnd")]


def _world_head(obj, bone: str, tail: bool = False) -> np.ndarray:
    """A bone's evaluated world position, the long way (for checking the bulk reader)."""
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    pb = ev.pose.bones[bone]
    return np.array(ev.matrix_world @ (pb.tail if tail else pb.head))


def _segment_errors(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Mean angle (degrees) per model segment between two (F, J, 3) joint tracks."""
    out = {}
    for p, c in SEGMENTS:
        i, j = CMU.index(p), CMU.index(c)
        u, v = a[:, j] - a[:, i], b[:, j] - b[:, i]
        cos = np.einsum("fi,fi->f", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        out[f"{p}->{c}"] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
    return out


def _keys(action, obj) -> dict[str, np.ndarray]:
    out = {}
    for fc in anim_compat.fcurves_for(action, obj):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[f"{fc.data_path}[{fc.array_index}]"] = co
    return out


@pytest.fixture
def actor(scene):
    obj = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(obj, range(F0, F1 + 1))
    return obj


# ---- reading ------------------------------------------------------------------------------
def test_reading_matches_evaluated_bones_and_respects_fbx_scale(scene):
    obj = rigs.build_mixamo_rig("Hero", location=(1.0, 2.0, 0.0))
    rigs.key_actor_motion(obj, range(F0, F1 + 1))
    mapping = resolve_mapping(obj, CMU)
    tracks = scene_io.read_joint_tracks(bpy.context, obj, mapping, CMU, F0, F1)
    assert tracks.shape == (F1 - F0 + 1, CMU.num_joints, 3) and np.isfinite(tracks).all()
    for f in (F0, 17, F1):
        scene.frame_set(f)
        np.testing.assert_allclose(tracks[f - F0, CMU.index("LeftHand")],
                                   _world_head(obj, "mixamorig:LeftHand"), atol=1e-5)
        np.testing.assert_allclose(tracks[f - F0, CMU.index("LeftHandIndex1End")],
                                   _world_head(obj, "mixamorig:LeftHandIndex3", tail=True), atol=1e-5)
    # scale 0.01 of the FBX-style object: metres, not centimetres (head about 1.6 m up)
    assert 1.4 < tracks[0, CMU.index("Head"), 2] < 1.8
    # the walk goes forward (-Y) 1.2 m/s for 39 frames at 24 fps
    moved = tracks[-1, 0] - tracks[0, 0]
    assert moved[1] == pytest.approx(-1.2 * (F1 - F0) / scene_io.scene_fps(scene), rel=1e-3)
    # coincident CMU joints sit on their parent; Neck1 halfway between Neck and Head
    np.testing.assert_allclose(tracks[:, CMU.index("LeftShoulder")], tracks[:, CMU.index("Spine1")])
    np.testing.assert_allclose(tracks[:, CMU.index("LHipJoint")], tracks[:, 0])
    np.testing.assert_allclose(tracks[:, CMU.index("Neck1")],
                               (tracks[:, CMU.index("Neck")] + tracks[:, CMU.index("Head")]) / 2)
    # doubling the object scale doubles every offset from the object origin
    origin = np.array(obj.matrix_world.translation)
    obj.scale = (0.02, 0.02, 0.02)
    twice = scene_io.read_joint_tracks(bpy.context, obj, mapping, CMU, F0, F0)
    np.testing.assert_allclose(twice[0] - origin, 2 * (tracks[0] - origin), atol=1e-5)


def test_reading_sees_constraints_and_nla(actor, scene):
    mapping = resolve_mapping(actor, CMU)
    plain = scene_io.read_joint_tracks(scene.view_layers[0].depsgraph, actor, mapping, CMU, F0, F1)
    target = bpy.data.objects.new("Target", None)
    scene.collection.objects.link(target)
    target.location = (0.3, -0.5, 1.2)
    con = actor.pose.bones["Hips"].constraints.new("COPY_LOCATION")  # (a connected bone would not move)
    con.target = target
    held = scene_io.read_joint_tracks(bpy.context, actor, mapping, CMU, F0, F1)
    np.testing.assert_allclose(held[:, 0], np.tile(target.location, (F1, 1)), atol=1e-5)
    assert np.abs(plain[:, 0] - held[:, 0]).max() > 0.1
    # everything moved rigidly with the root
    rel = held - held[:, :1]
    np.testing.assert_allclose(rel, plain - plain[:, :1], atol=1e-5)
    actor.pose.bones["Hips"].constraints.remove(con)
    # the same motion from an NLA strip instead of the active action
    ad = actor.animation_data
    ad.nla_tracks.new().strips.new("walk", F0, ad.action)
    ad.action = None
    np.testing.assert_allclose(scene_io.read_joint_tracks(bpy.context, actor, mapping, CMU, F0, F1),
                               plain, atol=1e-6)


def test_reading_restores_the_frame_even_on_error(actor, scene):
    scene.frame_set(7)
    mapping = resolve_mapping(actor, CMU)
    scene_io.read_joint_tracks(bpy.context, actor, mapping, CMU, F0, F1)
    assert scene.frame_current == 7
    rootless = RigMapping({k: v for k, v in mapping.joint_to_bone.items() if k != "Hips"},
                          mapping.tail_joints, mapping.preset, ["Hips"], [])
    with pytest.raises(MappingError, match="root joint 'Hips'"):
        scene_io.read_joint_tracks(bpy.context, actor, rootless, CMU, F0, F1)
    assert scene.frame_current == 7
    with pytest.raises(ValueError, match="frame range 9-3 is empty"):
        scene_io.read_joint_tracks(bpy.context, actor, mapping, CMU, 9, 3)


def test_units_axes_and_fps(scene):
    pts = np.array([[1.0, -2.0, 3.0]])
    np.testing.assert_allclose(scene_io.to_model_space(pts), [[1.0, 3.0, 2.0]])
    scene.unit_settings.scale_length = 0.01  # a centimetre scene: 1 unit = 1 cm
    np.testing.assert_allclose(scene_io.to_model_space(pts), [[0.01, 0.03, 0.02]])
    np.testing.assert_allclose(scene_io.from_model_space(scene_io.to_model_space(pts)), pts)
    scene.render.fps, scene.render.fps_base = 30000, 1001.0
    assert scene_io.scene_fps(scene) == pytest.approx(29.97002997)


def test_pins_read_the_reactors_animation(scene):
    reactor = rigs.build_rigify_rig("Reactor", location=(1.5, 0.0, 0.0))
    rigs.key_actor_motion(reactor, range(F0, F1 + 1))
    mapping = resolve_mapping(reactor, CMU)
    mask, pos = scene_io.read_pins(reactor, mapping, CMU, ["DEF-hand.L", "DEF-pelvis.L"], F0, F1)
    assert mask.shape == (F1, CMU.num_joints)
    # DEF-pelvis.L is mapped to no CMU joint, so only the left wrist is pinned
    assert set(np.flatnonzero(mask.any(axis=0))) == {CMU.index("LeftHand")} and mask.all(axis=0).any()
    for f in (F0, 23, F1):
        scene.frame_set(f)
        np.testing.assert_allclose(pos[f - F0, CMU.index("LeftHand")], _world_head(reactor, "DEF-hand.L"),
                                   atol=1e-5)
    with pytest.raises(MappingError, match="not bones of 'Reactor'"):
        scene_io.read_pins(reactor, mapping, CMU, ["nope"], F0, F1)


def test_keyed_frames_become_all_joint_constraints(scene):
    reactor = rigs.build_mixamo_rig("Reactor")
    mapping = resolve_mapping(reactor, CMU)
    assert scene_io.keyed_frame_constraints(reactor, mapping, CMU, F0, F1)[0] == []
    rigs.key_actor_motion(reactor, [5, 20, 33, 60])
    frames, mask, pos = scene_io.keyed_frame_constraints(reactor, mapping, CMU, F0, F1)
    assert frames == [5, 20, 33]
    rows = np.flatnonzero(mask.any(axis=1)) + F0
    assert rows.tolist() == frames
    exact = scene_io.constrained_joints(mapping, CMU)
    assert (mask[4] == exact).all() and not exact[CMU.index("Neck1")] and exact[CMU.index("LeftShoulder")]
    full = scene_io.read_joint_tracks(bpy.context, reactor, mapping, CMU, F0, F1)
    np.testing.assert_allclose(pos[[f - F0 for f in frames]], full[[f - F0 for f in frames]], atol=1e-6)


# ---- baking -------------------------------------------------------------------------------
def test_bake_keys_every_mapped_bone_and_leaves_existing_actions_alone(actor, scene):
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    reactor = rigs.build_cmu_rig("Reactor", location=(2.0, 0.0, 0.0))
    rigs.key_actor_motion(reactor, range(1, 11))
    old = anim_compat.current_action(reactor)
    old_keys = _keys(old, reactor)
    mapping = resolve_mapping(reactor, CMU)
    action = bake.bake_reaction(reactor, joints, mapping, CMU, 100, "ReMoS_seed1")
    assert action != old and action.name == "ReMoS_seed1"
    assert anim_compat.current_action(reactor) == old  # baking does not assign
    old_after = _keys(old, reactor)
    assert old_after.keys() == old_keys.keys()
    assert all(np.array_equal(old_keys[k], old_after[k]) for k in old_keys)
    keys = _keys(action, reactor)
    frames = np.arange(100, 100 + F1 - F0 + 1, dtype=np.float32)
    for bone in set(mapping.joint_to_bone.values()):  # the CMU rig's bones are ZXY Euler
        for i in range(3):
            co = keys[f'pose.bones["{bone}"].rotation_euler[{i}]']
            np.testing.assert_array_equal(co[0::2], frames)
        assert f'pose.bones["{bone}"].rotation_quaternion[0]' not in keys
        assert reactor.pose.bones[bone].rotation_mode == "ZXY"  # never changed
    np.testing.assert_array_equal(keys['pose.bones["Hips"].location[0]'][0::2], frames)
    assert anim_compat.action_keyed_frames(action, reactor) == frames.astype(int).tolist()
    previous = bake.assign_result(reactor, action)
    assert previous == old and old.use_fake_user
    assert anim_compat.current_action(reactor) == action


@pytest.mark.parametrize("builder", [rigs.build_cmu_rig, rigs.build_mixamo_rig, rigs.build_rigify_rig],
                         ids=["cmu", "mixamo", "rigify"])
def test_bake_fidelity(actor, scene, builder):
    """Baked then evaluated reactor joint directions match the joints it was given (< 3 deg)."""
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    reactor = builder("Reactor", location=(1.0, 1.5, 0.0))
    mapping = resolve_mapping(reactor, CMU)
    bake.assign_result(reactor, bake.bake_reaction(reactor, joints, mapping, CMU, F0, "baked"))
    back = scene_io.read_joint_tracks(bpy.context, reactor, mapping, CMU, F0, F1)
    errors = _segment_errors(joints, back)
    mean = float(np.mean(list(errors.values())))
    limbs = float(np.mean([v for k, v in errors.items() if "Thumb" not in k]))
    print(f"\nbake fidelity {builder.__name__}: mean {mean:.3f} deg, without thumbs {limbs:.3f} deg")
    assert mean < 3.0, errors
    assert limbs < 1.0, errors
    # the root follows the model root horizontally
    np.testing.assert_allclose(back[:, 0, :2], joints[:, 0, :2], atol=1e-4)
    if builder is rigs.build_cmu_rig:  # same proportions: every joint lands where it was
        assert np.abs(back - joints).max() < 1e-3


def test_clavicles_stay_rigid_when_the_model_has_no_clavicle_bone(actor, scene):
    """CMU LeftShoulder sits on Spine1: a Mixamo clavicle is left rigid, a BVH one is solved."""
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    for builder, clavicle, solved in ((rigs.build_mixamo_rig, "mixamorig:LeftShoulder", False),
                                      (rigs.build_cmu_rig, "LeftShoulder", True)):
        reactor = builder("R_" + builder.__name__)
        mapping = resolve_mapping(reactor, CMU)
        rest = bake.rig_rest(reactor)
        bone_joint = bake.bone_joint_array(rest, mapping, CMU)
        assert (bone_joint[rest.bone_names.index(clavicle)] >= 0) == solved
        action = bake.bake_reaction(reactor, joints, mapping, CMU, F0, "b")
        if not solved:  # (the Mixamo rig is in quaternion mode)
            w = _keys(action, reactor)[f'pose.bones["{clavicle}"].rotation_quaternion[0]'][1::2]
            np.testing.assert_allclose(w, 1.0, atol=1e-6)


def test_bake_fidelity_on_the_real_cmu_take(scene, cmu_pair_dir):
    """The real CMU BVH, imported by Blender's BVH importer, read and baked onto Mixamo and Rigify."""
    bpy.ops.import_anim.bvh(filepath=str(cmu_pair_dir / "a.bvh"), global_scale=rigs.CMU_UNIT_M,
                            frame_start=1, update_scene_fps=False, update_scene_duration=False)
    bvh = bpy.context.active_object
    mapping = resolve_mapping(bvh, CMU)
    assert mapping.preset == "cmu_bvh" and not mapping.missing_required and not mapping.missing_optional
    joints = scene_io.read_joint_tracks(bpy.context, bvh, mapping, CMU, 2, 121)
    for builder in (rigs.build_mixamo_rig, rigs.build_rigify_rig):
        reactor = builder(builder.__name__, location=(0.0, 3.0, 0.0))
        rm = resolve_mapping(reactor, CMU)
        bake.assign_result(reactor, bake.bake_reaction(reactor, joints, rm, CMU, 2, "real"))
        errors = _segment_errors(joints, scene_io.read_joint_tracks(bpy.context, reactor, rm, CMU, 2, 121))
        mean = float(np.mean(list(errors.values())))
        print(f"\nreal CMU take -> {builder.__name__}: mean {mean:.3f} deg")
        assert mean < 3.0, errors


def test_bake_rejects_bad_input(actor, scene):
    mapping = resolve_mapping(actor, CMU)
    with pytest.raises(ValueError, match=r"shape \(frames, 31, 3\)"):
        bake.bake_reaction(actor, np.zeros((5, 30, 3)), mapping, CMU, 1, "bad")
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    with pytest.raises(MappingError, match="not an armature"):
        bake.bake_reaction(mesh, np.zeros((5, 31, 3)), mapping, CMU, 1, "bad")
    n_actions = len(bpy.data.actions)
    with pytest.raises(ValueError, match="NaN"):
        bake.bake_reaction(actor, np.full((5, 31, 3), np.nan), mapping, CMU, 1, "bad")
    assert len(bpy.data.actions) == n_actions  # nothing half-made left behind


@pytest.mark.parametrize("builder, branch", [(rigs.build_mixamo_rig, "mixamorig:Spine2"),
                                             (rigs.build_rigify_rig, "DEF-spine.003")],
                         ids=["mixamo", "rigify"])
def test_chest_twist_reaches_arms_hanging_below_the_chest_bone(scene, builder, branch):
    """The clavicles hang from a bone (Mixamo Spine2, Rigify DEF-spine.003) below the one mapped
    to the cmu chest Spine1 (Neck, DEF-spine.004): a chest yaw must still move the arms.

    Fair comparison: the joints are read from an actor of the same rig walking with a +-8 deg
    spine yaw against a -+6 deg hips yaw (plus arm swing and a right-arm reach), so the reactor
    has exactly the joints' proportions (height scale 1, no scaling needed) and must put the
    shoulders and wrists back where they were; evaluated world positions are compared as they
    are. Before the twist went to the branch bone they were off by 4.1 cm, now < 1 mm."""
    actor = builder("Actor")
    rigs.key_actor_motion(actor, range(F0, F1 + 1))
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    reactor = builder("Reactor", location=(1.0, 1.5, 0.0))
    mapping = resolve_mapping(reactor, CMU)
    rest = bake.rig_rest(reactor)
    bone_joint = bake.bone_joint_array(rest, mapping, CMU)
    b = rest.bone_names.index(branch)
    chest = rest.bone_names.index(mapping.joint_to_bone["Spine1"])
    arm = rest.bone_names.index(mapping.joint_to_bone["LeftArm"])
    assert bone_joint[b] == -1 and chest != b  # the case at issue
    assert all(_descends_from(rest, k, b) for k in (chest, arm)) and not _descends_from(rest, arm, chest)
    # the data really turns the chest against the hips (shoulder line vs hip line, about up)
    def heading(left, right):
        v = joints[:, CMU.index(left)] - joints[:, CMU.index(right)]
        return np.degrees(np.arctan2(v[:, 1], v[:, 0]))
    twist = heading("LeftArm", "RightArm") - heading("LeftUpLeg", "RightUpLeg")
    assert np.ptp(twist) > 20.0
    bake.assign_result(reactor, bake.bake_reaction(reactor, joints, mapping, CMU, F0, "twist"))
    back = scene_io.read_joint_tracks(bpy.context, reactor, mapping, CMU, F0, F1)
    err = {n: float(np.linalg.norm(back[:, CMU.index(n)] - joints[:, CMU.index(n)], axis=-1).max())
           for n in ("LeftArm", "RightArm", "LeftHand", "RightHand", "Head")}
    print(f"\nchest twist {builder.__name__}: max error (cm) " +
          ", ".join(f"{k} {100 * v:.3f}" for k, v in err.items()))
    assert max(err.values()) < 0.01, err


def _descends_from(rest, child: int, ancestor: int) -> bool:
    p = int(rest.parents[child])
    while p >= 0 and p != ancestor:
        p = int(rest.parents[p])
    return p == ancestor


# ---- rotation modes: bake in each bone's own mode, never change it -----------------------------
MODES = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "AXIS_ANGLE", "QUATERNION")


def _test_quaternions(rng) -> np.ndarray:
    """Random unit quaternions plus gimbal-lock ones (+-90 deg about each axis), either sign."""
    q = rng.normal(size=(300, 4))
    c = np.cos(np.pi / 4)
    for a in range(3):
        for s in (1.0, -1.0):
            g = np.zeros(4)
            g[0], g[1 + a] = c, s * c
            q = np.concatenate([q, g[None], -g[None]])
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@pytest.mark.parametrize("order", sorted(EULER_ORDERS))
def test_quaternion_to_euler_matches_mathutils(order):
    rng = np.random.default_rng(11)
    q = _test_quaternions(rng)
    ours = quaternion_to_euler(q, order, compatible=False)
    theirs = np.array([Quaternion(x).to_euler(order) for x in q])
    np.testing.assert_allclose(ours, theirs, atol=2e-5)
    # and the angles really are that rotation in Blender's convention for the order
    for e, x in zip(ours[::10], q[::10]):
        np.testing.assert_allclose(np.array(Euler(e, order).to_matrix()),
                                   np.array(Quaternion(x).to_matrix()), atol=1e-5)
    # over time: like to_euler(order, previous) (make_compatible), on a path that turns 3.5 times
    t = np.linspace(0.0, 1.0, 400)[:, None]
    axis = np.array([0.3, 0.9, -0.2]) / np.linalg.norm([0.3, 0.9, -0.2])
    path = np.concatenate([np.cos(7 * np.pi * t), np.sin(7 * np.pi * t) * axis], axis=1)
    path *= np.where(rng.random((400, 1)) < 0.5, -1.0, 1.0)   # random signs: same rotations
    ours = quaternion_to_euler(path, order)
    prev, theirs = None, []
    for x in path:
        prev = Quaternion(x).to_euler(order) if prev is None else Quaternion(x).to_euler(order, prev)
        theirs.append(prev)
    np.testing.assert_allclose(ours, np.array(theirs), atol=1e-4)
    assert np.abs(np.diff(ours, axis=0)).max() < np.pi
    assert np.ptp(ours, axis=0).max() > 2 * np.pi   # it unwrapped instead of jumping back
    # time along axis 0 with more axes after it: each column on its own
    both = quaternion_to_euler(np.stack([path, path[::-1]], axis=1), order)
    np.testing.assert_allclose(both[:, 0], ours)
    with pytest.raises(ValueError, match="Euler order must be one of"):
        quaternion_to_euler(q, "XXY")
    with pytest.raises(ValueError, match="zero-length"):
        quaternion_to_euler(np.zeros((2, 4)), order)


def test_quaternion_to_axis_angle_is_the_same_rotation_and_continuous():
    rng = np.random.default_rng(12)
    q = _test_quaternions(rng)
    q[5] = (1.0, 0.0, 0.0, 0.0)                       # identity: keeps the previous axis
    aa = quaternion_to_axis_angle(q)
    for (angle, *axis), x in zip(aa, q):
        np.testing.assert_allclose(np.array(Quaternion(axis, angle).to_matrix()),
                                   np.array(Quaternion(x).to_matrix()), atol=1e-6)
    np.testing.assert_allclose(aa[5, 1:], aa[4, 1:])
    t = np.linspace(-1.0, 1.0, 200)[:, None]           # a swing through the identity, both ways
    axis = np.array([0.0, 0.6, 0.8])
    swing = np.concatenate([np.cos(1.5 * t), np.sin(1.5 * t) * axis], axis=1)
    aa = quaternion_to_axis_angle(swing)
    assert np.abs(np.diff(aa, axis=0)).max() < 0.05   # no axis flip at the identity
    np.testing.assert_allclose(np.abs(aa[:, 1:] @ axis), 1.0, atol=1e-9)


def _pose_matrices(obj, frames) -> np.ndarray:
    """(frames, bones, 4, 4) evaluated world matrices of every pose bone."""
    scene, out = bpy.context.scene, []
    for f in frames:
        scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ev.matrix_world)
        out.append([mw @ np.array(pb.matrix) for pb in ev.pose.bones])
    return np.array(out)


def test_an_euler_rigs_previous_action_plays_as_before_after_a_bake(actor, scene):
    """A ZXY Euler rig with its own keyed Euler action: bake a reaction, assign it, put the old
    action back: the rig evaluates exactly as before and no rotation mode changed."""
    reactor = rigs.build_cmu_rig("Reactor", location=(2.0, 0.0, 0.0))
    modes = {pb.name: pb.rotation_mode for pb in reactor.pose.bones}
    assert set(modes.values()) == {"ZXY"}
    rigs.key_actor_motion(reactor, range(F0, F1 + 1))     # keys rotation_euler (ZXY)
    old = anim_compat.current_action(reactor)
    assert any(k.endswith("rotation_euler[0]") for k in _keys(old, reactor))
    frames = [F0, 9, 17, 26, F1]
    before = _pose_matrices(reactor, frames)
    # the reaction: the actor's walk turned 120 degrees and moved, so it differs from the old one
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    c, s = np.cos(np.radians(120.0)), np.sin(np.radians(120.0))
    joints = joints @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + (0.5, 0.2, 0.0)
    mapping = resolve_mapping(reactor, CMU)
    action = bake.bake_reaction(reactor, joints, mapping, CMU, F0, "ReMoS_seed0")
    assert {pb.name: pb.rotation_mode for pb in reactor.pose.bones} == modes
    keys = _keys(action, reactor)
    assert not any("rotation_quaternion" in k for k in keys)
    bake.assign_result(reactor, action)
    np.testing.assert_allclose(scene_io.read_joint_tracks(bpy.context, reactor, mapping, CMU, F0, F1),
                               joints, atol=1e-3)                   # the bake is the reaction
    assert np.abs(_pose_matrices(reactor, frames) - before).max() > 0.1
    anim_compat.assign_action(reactor, old)
    np.testing.assert_allclose(_pose_matrices(reactor, frames), before, atol=1e-5)
    assert {pb.name: pb.rotation_mode for pb in reactor.pose.bones} == modes


def test_bake_fidelity_with_every_rotation_mode(actor, scene):
    """Bones in all six Euler orders, axis-angle and quaternion: each keyed in its own mode,
    modes unchanged, and the evaluated joints are the given ones; a spinning take stays
    continuous (Euler channels unwrap instead of jumping by a turn)."""
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    root = joints[:, :1].copy()
    spin = np.linspace(0.0, 4 * np.pi, F1 - F0 + 1)           # two full turns about the vertical
    c, s = np.cos(spin), np.sin(spin)
    rot = np.zeros((len(spin), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    joints = np.einsum("fij,fkj->fki", rot, joints - root) + root
    reactor = rigs.build_cmu_rig("Reactor", location=(1.0, 1.5, 0.0))
    for k, pb in enumerate(reactor.pose.bones):
        pb.rotation_mode = MODES[k % len(MODES)]
    reactor.pose.bones["Hips"].rotation_mode = "ZXY"
    modes = {pb.name: pb.rotation_mode for pb in reactor.pose.bones}
    mapping = resolve_mapping(reactor, CMU)
    action = bake.bake_reaction(reactor, joints, mapping, CMU, F0, "modes")
    assert {pb.name: pb.rotation_mode for pb in reactor.pose.bones} == modes
    keys = _keys(action, reactor)
    prop = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}
    for bone in set(mapping.joint_to_bone.values()):
        path, n = prop.get(modes[bone], ("rotation_euler", 3))
        assert all(f'pose.bones["{bone}"].{path}[{i}]' in keys for i in range(n)), bone
        others = {"rotation_quaternion", "rotation_axis_angle", "rotation_euler"} - {path}
        assert not any(k.startswith(f'pose.bones["{bone}"].{o}') for o in others for k in keys), bone
    assert set(modes[b] for b in mapping.joint_to_bone.values()) == set(MODES)
    hips = np.stack([keys[f'pose.bones["Hips"].rotation_euler[{i}]'][1::2] for i in range(3)], 1)
    assert np.abs(np.diff(hips, axis=0)).max() < np.pi and np.ptp(hips, axis=0).max() > 2 * np.pi
    bake.assign_result(reactor, action)
    back = scene_io.read_joint_tracks(bpy.context, reactor, mapping, CMU, F0, F1)
    assert np.abs(back - joints).max() < 1e-3          # same proportions: every joint where it was
    # between the keys the spin stays smooth: a hand at each half frame is near its neighbours' mean
    hand = CMU.index("LeftHand")
    for f in range(F0, F1, 3):
        scene.frame_set(f, subframe=0.5)
        ev = reactor.evaluated_get(bpy.context.evaluated_depsgraph_get())
        got = np.array(ev.matrix_world @ ev.pose.bones["LeftHand"].head)
        mid = (back[f - F0, hand] + back[f - F0 + 1, hand]) / 2
        assert np.linalg.norm(got - mid) < 0.03, f


def test_a_quaternion_rig_still_gets_quaternion_curves(actor, scene):
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, CMU), CMU, F0, F1)
    reactor = rigs.build_mixamo_rig("Reactor")
    assert {pb.rotation_mode for pb in reactor.pose.bones} == {"QUATERNION"}
    mapping = resolve_mapping(reactor, CMU)
    keys = _keys(bake.bake_reaction(reactor, joints, mapping, CMU, F0, "q"), reactor)
    for bone in set(mapping.joint_to_bone.values()):
        assert all(f'pose.bones["{bone}"].rotation_quaternion[{i}]' in keys for i in range(4)), bone
    assert not any("rotation_euler" in k or "rotation_axis_angle" in k for k in keys)
    assert {pb.rotation_mode for pb in reactor.pose.bones} == {"QUATERNION"}
