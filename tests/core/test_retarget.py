"""Retargeting model joints onto rigs with other proportions, rest poses and bone rolls."""
from __future__ import annotations

import numpy as np
import pytest

from model_core.rig.posed import posed_heads, posed_matrices
from model_core.rig.rest import FingerChain, RetargetResult, RigRest
from model_core.rig.retarget import retarget
from model_core.rotations import make_compatible
from model_core.skeleton import preset
from retarget_rigs import (chest_twist_poses, cmu_offsets, cmu_rig, mixamo_branch_rig,
                           random_poses, remocap_offsets, remocap_rig, rest_positions,
                           rotvec_matrix, somof_offsets, somof_rig, stylized_rig)

CMU = preset("cmu")
REMOCAP = preset("remocap")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("...i,...i->...", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _perp(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    u = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return v - np.einsum("...i,...i->...", v, u)[..., None] * u


def _delta(rig, matrices: np.ndarray, bone: str) -> np.ndarray:
    """Armature-space rotation (N, 3, 3) from the bone's rest to its posed orientation."""
    b = rig.bone(bone)
    return matrices[:, b, :3, :3] @ rig.rest.rest_rotations[b].T


def _j(joints: np.ndarray, name: str, skel=CMU) -> np.ndarray:
    return joints[:, skel.index(name)]


@pytest.fixture(scope="module")
def cmu_joints() -> np.ndarray:
    return random_poses(CMU, cmu_offsets(CMU), 120, np.random.default_rng(1), spread=0.5)


@pytest.fixture(scope="module")
def stylized(cmu_joints):
    rig = stylized_rig(CMU, np.random.default_rng(2))
    res = retarget(rig.rest, rig.bone_joint, cmu_joints, CMU, rig.fingers)
    return rig, res, posed_matrices(rig.rest, res)


# (rig bone, rig bone it aims at, model joint, model child joint) for the stylized rig,
# written out by hand: the spine skips an unmapped bone, the clavicle aims from the
# coincident model LeftShoulder, the right wrist aims at an unmapped finger chain's base.
STYLIZED_AIMS = [
    ("Hips", "Spine", "Hips", "Spine"), ("Spine", "Chest", "Spine", "Spine1"),
    ("Chest", "Neck", "Spine1", "Neck1"), ("Neck", "Head", "Neck1", "Head"),
    ("LeftHand", "left_index_1", "LeftHand", "LeftHandIndex1"),
    ("RightHand", "right_index_1", "RightHand", "RightHandIndex1"),
] + [(f"{s}{a}", f"{s}{b}", f"{s}{a}", f"{s}{b}") for s in ("Left", "Right") for a, b in (
    ("Shoulder", "Arm"), ("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"),
    ("Leg", "Foot"), ("Foot", "ToeBase"))]


def test_bone_directions_follow_the_model_on_a_differently_proportioned_rig(stylized, cmu_joints):
    rig, res, mats = stylized
    heads = mats[:, :, :3, 3]
    assert {rig.bone(a) for a, *_ in STYLIZED_AIMS} == {
        b for b in np.flatnonzero(rig.bone_joint >= 0) if CMU.joint_names[rig.bone_joint[b]]
        not in ("Head", "LeftToeBase", "RightToeBase", "LeftHandIndex1")}  # all with an aim
    for bone, child, joint, joint_child in STYLIZED_AIMS:
        err = _angle_deg(heads[:, rig.bone(child)] - heads[:, rig.bone(bone)],
                         _j(cmu_joints, joint_child) - _j(cmu_joints, joint))
        assert err.mean() < 0.5 and err.max() < 0.5, (bone, err.mean(), err.max())


def test_remocap_rig_follows_body_directions():
    rng = np.random.default_rng(5)
    rig = remocap_rig(REMOCAP, rng)
    joints = random_poses(REMOCAP, remocap_offsets(REMOCAP), 60, rng)
    heads = posed_heads(rig.rest, retarget(rig.rest, rig.bone_joint, joints, REMOCAP, rig.fingers))
    checked = 0
    for b in np.flatnonzero(rig.bone_joint >= 0):
        kids = [c for c in range(rig.rest.num_bones) if rig.rest.parents[c] == b
                and rig.bone_joint[c] >= 0]
        if len(kids) != 1:
            continue  # hips/chest branch: their children are checked from their own bones
        j, k = rig.bone_joint[b], rig.bone_joint[kids[0]]
        err = _angle_deg(heads[:, kids[0]] - heads[:, b], joints[:, k] - joints[:, j])
        assert err.mean() < 0.5, (rig.rest.bone_names[b], err.mean())
        checked += 1
    assert checked >= 16


def test_exact_proportions_reproduce_the_joints_in_a_pose_with_random_rolls(cmu_joints):
    rig = cmu_rig(CMU, np.random.default_rng(3), a_pose=0.7)  # A-pose rest, model is T-pose
    res = retarget(rig.rest, rig.bone_joint, cmu_joints, CMU, rig.fingers)
    assert res.height_scale == pytest.approx(1.0, abs=1e-12)
    mapped = np.flatnonzero(rig.bone_joint >= 0)
    heads = posed_heads(rig.rest, res)
    np.testing.assert_allclose(heads[:, mapped], cmu_joints[:, rig.bone_joint[mapped]], atol=1e-6)
    # the identity mapping onto a rig without rolls gives the same heads: rolls only change
    # the local quaternions, never the pose
    plain = cmu_rig(CMU, None, a_pose=0.7)
    res_plain = retarget(plain.rest, plain.bone_joint, cmu_joints, CMU, plain.fingers)
    np.testing.assert_allclose(posed_heads(plain.rest, res_plain), heads, atol=1e-9)
    assert not np.allclose(res_plain.rotations, res.rotations, atol=1e-3)


def test_quaternions_are_unit_and_sign_continuous_over_two_turns():
    rng = np.random.default_rng(4)
    joints = random_poses(CMU, cmu_offsets(CMU), 400, rng, spread=0.6, smooth=True)
    rig = stylized_rig(CMU, rng)
    q = retarget(rig.rest, rig.bone_joint, joints, CMU, rig.fingers).rotations
    assert q.shape == (400, rig.rest.num_bones, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    dots = np.einsum("tbi,tbi->tb", q[1:], q[:-1])
    assert dots.min() > 0.9  # smooth motion: consecutive keys are close, never flipped
    root = rig.bone("Hips")
    assert np.ptp(q[:, root, 0]) > 1.5  # two full turns: the root quaternion does go round
    unmapped = rig.bone("SpineMid")
    assert np.array_equal(q[:, unmapped], np.tile([1.0, 0, 0, 0], (400, 1)))


def test_make_compatible_flips_against_the_previous_frame():
    q = np.array([[1.0, 0, 0, 0], [-0.99, -0.1, 0, 0], [0.98, 0.2, 0, 0], [-0.97, -0.3, 0, 0]])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    out = make_compatible(q[:, None])[:, 0]
    assert (out[:, 0] > 0).all() and np.allclose(np.abs(out), np.abs(q))


def test_root_keeps_horizontal_position_and_scales_height(stylized, cmu_joints):
    rig, res, mats = stylized
    rest = rig.rest.heads

    def leg(pos, hip, knee, ankle):
        return np.linalg.norm(pos[knee] - pos[hip]) + np.linalg.norm(pos[ankle] - pos[knee])

    rig_leg = np.mean([leg(rest, rig.bone(f"{s}UpLeg"), rig.bone(f"{s}Leg"), rig.bone(f"{s}Foot"))
                       for s in ("Left", "Right")])
    model_leg = np.mean([leg(cmu_joints[0], *CMU.indices([f"{s}UpLeg", f"{s}Leg", f"{s}Foot"]))
                         for s in ("Left", "Right")])
    scale = rig_leg / model_leg
    assert abs(scale - 1.0) > 0.05  # the rig really is taller: the check below means something
    assert res.height_scale == pytest.approx(scale, rel=1e-9)
    root = mats[:, rig.bone("Hips"), :3, 3]
    target = _j(cmu_joints, "Hips")
    np.testing.assert_allclose(root[:, :2], target[:, :2], atol=1e-9)
    np.testing.assert_allclose(root[:, 2], scale * target[:, 2], atol=1e-9)
    assert res.root_index == rig.bone("Hips")  # below the unmapped "root" bone


def test_root_height_uses_the_up_axis_given():
    rng = np.random.default_rng(6)
    rig = stylized_rig(CMU, rng)
    joints = random_poses(CMU, cmu_offsets(CMU), 10, rng)
    turn = rotvec_matrix(np.array([np.pi / 2, 0, 0]))  # armature whose up is -Y
    res = retarget(rig.rest, rig.bone_joint, joints, CMU, rig.fingers)
    rest_turned = RigRest(rig.rest.bone_names, rig.rest.parents, rig.rest.heads @ turn.T,
                          rig.rest.tails @ turn.T, turn @ rig.rest.rest_rotations)
    res_turned = retarget(rest_turned, rig.bone_joint, joints @ turn.T, CMU, rig.fingers,
                          up=turn @ np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(posed_heads(rest_turned, res_turned),
                               posed_heads(rig.rest, res) @ turn.T, atol=1e-9)


def test_yaw_of_the_target_rotates_the_root_by_the_same_yaw(stylized, cmu_joints):
    rig, res, mats = stylized
    yaw = rotvec_matrix(np.array([0.0, 0.0, 1.1]))
    res_y = retarget(rig.rest, rig.bone_joint, cmu_joints @ yaw.T, CMU, rig.fingers)
    mats_y = posed_matrices(rig.rest, res_y)
    hips = rig.bone("Hips")
    np.testing.assert_allclose(mats_y[:, hips, :3, :3], yaw @ mats[:, hips, :3, :3], atol=1e-9)
    np.testing.assert_allclose(mats_y[:, :, :3, 3], mats[:, :, :3, 3] @ yaw.T, atol=1e-9)


def test_hips_chest_and_wrist_twist_come_from_their_lines(stylized, cmu_joints):
    rig, res, mats = stylized
    heads = rig.rest.heads
    cases = [  # bone, primary model pair, rest secondary vector, model secondary pair
        ("Hips", ("Hips", "Spine"), heads[rig.bone("LeftUpLeg")] - heads[rig.bone("RightUpLeg")],
         ("RightUpLeg", "LeftUpLeg")),
        ("Chest", ("Spine1", "Neck1"), heads[rig.bone("LeftArm")] - heads[rig.bone("RightArm")],
         ("RightArm", "LeftArm")),
        ("LeftHand", ("LeftHand", "LeftHandIndex1"),
         rig.rest.tails[rig.bone("left_thumb_3")] - heads[rig.bone("LeftHand")],
         ("LeftHand", "LThumbEnd")),
    ]
    for bone, (a, b), rest_sec, (c, d) in cases:
        axis = _j(cmu_joints, b) - _j(cmu_joints, a)
        posed = _delta(rig, mats, bone) @ rest_sec
        err = _angle_deg(_perp(posed, axis), _perp(_j(cmu_joints, d) - _j(cmu_joints, c), axis))
        assert err.max() < 0.01, (bone, err.max())


def test_bent_limbs_align_their_bend_plane_and_bend_like_a_hinge(stylized, cmu_joints):
    rig, res, mats = stylized
    heads = rig.rest.heads
    seen = 0
    for upper, lower, end in (("LeftArm", "LeftForeArm", "LeftHand"),
                              ("RightUpLeg", "RightLeg", "RightFoot")):
        u, m, e = (rig.bone(n) for n in (upper, lower, end))
        rest_n = np.cross(heads[m] - heads[u], heads[e] - heads[m])
        assert np.linalg.norm(rest_n) > 1e-3  # the rig's rest limb is bent
        a = _j(cmu_joints, lower) - _j(cmu_joints, upper)
        b = _j(cmu_joints, end) - _j(cmu_joints, lower)
        target_n = np.cross(a, b)
        bent = _angle_deg(a, b) > 26.0
        assert bent.sum() > 20
        for bone in (upper, lower):  # upper: plane aligned; lower: turns about the normal only
            err = _angle_deg(_delta(rig, mats, bone)[bent] @ rest_n, target_n[bent])
            assert err.max() < 0.01, (bone, err.max())
        seen += 1
    assert seen == 2


def test_straight_rest_limbs_and_spine_keep_the_minimal_swing(cmu_joints):
    rig = cmu_rig(CMU, np.random.default_rng(7))  # T-pose: straight arms and legs
    res = retarget(rig.rest, rig.bone_joint, cmu_joints, CMU, rig.fingers)
    # each bone aims along its own +Y (tail = child head): no twist about it, local y == 0
    for name in ("LeftArm", "LeftForeArm", "RightUpLeg", "RightLeg", "Spine", "Neck1"):
        assert np.abs(res.rotations[:, rig.bone(name), 2]).max() < 1e-9, name
    # while the hips do take a twist of their own
    assert np.abs(res.rotations[:, rig.bone("Hips"), 2]).max() > 0.1


def test_cmu_finger_chains_follow_the_index_and_thumb(stylized, cmu_joints):
    rig, res, mats = stylized
    _check_fingers(rig, mats, lambda side, finger: (
        (f"{side}Hand", f"{side[0]}ThumbEnd") if finger == "thumb"
        else (f"{side}HandIndex1", f"{side}HandIndex1End")), cmu_joints, CMU)


def test_remocap_finger_chains_follow_their_own_fingers():
    rng = np.random.default_rng(8)
    rig = remocap_rig(REMOCAP, rng)
    joints = random_poses(REMOCAP, remocap_offsets(REMOCAP), 40, rng, spread=0.4)
    mats = posed_matrices(rig.rest, retarget(rig.rest, rig.bone_joint, joints, REMOCAP, rig.fingers))
    _check_fingers(rig, mats, lambda side, finger: (
        f"{side}Hand{finger.capitalize()}1", f"{side}Hand{finger.capitalize()}3End"), joints, REMOCAP)
    # wrist: aims at the index base (the index chain's first head) with the thumb as twist
    heads = posed_heads(rig.rest, retarget(rig.rest, rig.bone_joint, joints, REMOCAP, rig.fingers))
    err = _angle_deg(heads[:, rig.bone("LeftIndex1")] - heads[:, rig.bone("LeftHand")],
                     _j(joints, "LeftHandIndex1", REMOCAP) - _j(joints, "LeftHand", REMOCAP))
    assert err.max() < 0.01


def _check_fingers(rig, mats, pair, joints, skel):
    assert len(rig.fingers) == 10
    for chain in rig.fingers:
        side = chain.side.capitalize()
        a, b = pair(side, chain.finger)
        want = joints[:, skel.index(b)] - joints[:, skel.index(a)]
        for i, bone in enumerate(chain.bones):
            length = np.linalg.norm(rig.rest.tails[bone] - rig.rest.heads[bone])
            tail = mats[:, bone, :3, 3] + mats[:, bone, :3, 1] * length
            end = mats[:, chain.bones[i + 1], :3, 3] if i + 1 < len(chain.bones) else tail
            err = _angle_deg(end - mats[:, bone, :3, 3], want)
            assert err.max() < 1.0, (chain.side, chain.finger, i, err.max())


def test_posed_heads_follow_blender_pose_math_by_hand():
    # two bones, parent rotated 90 degrees about Z, child rest offset along the parent's +Y
    rz = rotvec_matrix(np.array([0.0, 0.0, np.pi / 2]))
    rest = RigRest(("a", "b"), np.array([-1, 0]), np.array([[1.0, 0, 0], [1.0, 1.0, 0]]),
                   np.array([[1.0, 1.0, 0], [1.0, 2.0, 0]]), np.stack([np.eye(3), np.eye(3)]))
    q = np.array([[[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], [1.0, 0, 0, 0]]])
    res = RetargetResult(rotations=q, root_location=np.array([[0.0, 0.0, 2.0]]), root_index=0)
    heads = posed_heads(rest, res)[0]
    np.testing.assert_allclose(heads[0], [1.0, 0.0, 2.0], atol=1e-12)  # location in the rest frame
    np.testing.assert_allclose(heads[1], heads[0] + rz @ [0.0, 1.0, 0.0], atol=1e-12)



# ---- where the arms branch: the chest twist must reach the bone the clavicles hang from -------
def test_chest_twist_reaches_arms_hanging_below_the_chest_bone():
    """Mixamo branching (clavicles on an unmapped Spine2 below the Neck mapped to the cmu chest
    Spine1) with the model's exact proportions: a chest twisted +-15 deg against the spine, arms
    posed at random, and every mapped head, shoulders and wrists included, lands on its joint
    (before the branch twist the shoulders and wrists were off by ~20 cm here)."""
    rng = np.random.default_rng(13)
    rig = mixamo_branch_rig(CMU, rng, a_pose=0.5)
    upper, neck = rig.bone("Spine2"), rig.bone("Neck")
    assert rig.bone_joint[upper] == -1 and CMU.joint_names[rig.bone_joint[neck]] == "Spine1"
    assert rig.rest.parents[rig.bone("LeftShoulder")] == upper == rig.rest.parents[neck]
    joints = chest_twist_poses(CMU, cmu_offsets(CMU), 60, rng, degrees=15.0)
    res = retarget(rig.rest, rig.bone_joint, joints, CMU, rig.fingers)
    heads = posed_heads(rig.rest, res)
    mapped = np.flatnonzero(rig.bone_joint >= 0)
    err = np.linalg.norm(heads[:, mapped] - joints[:, rig.bone_joint[mapped]], axis=-1)
    assert err.max() < 1e-3, rig.rest.bone_names[mapped[np.argmax(err.max(axis=0))]]
    # the twist is Spine2's own (a turn about its axis to the Neck head), not inherited
    angle = 2 * np.degrees(np.arccos(np.clip(np.abs(res.rotations[:, upper, 0]), 0.0, 1.0)))
    assert angle.mean() > 5.0
    np.testing.assert_allclose(np.abs(res.rotations[:, upper, 2]), np.sin(np.radians(angle) / 2),
                               atol=1e-9)  # local +Y = the bone's own axis (tail = Neck head)


def test_chest_twist_on_a_differently_proportioned_rig_with_low_clavicles():
    """The stylized rig with its clavicles (unmapped, as the bake leaves them) on the unmapped
    SpineMid below the Chest: the posed shoulder line follows the target about the SpineMid
    axis, and the spine, neck and head land exactly where they do with the clavicles on Chest."""
    joints = random_poses(CMU, cmu_offsets(CMU), 120, np.random.default_rng(1), spread=0.5)
    heads = {}
    for on in ("Chest", "SpineMid"):
        rig = stylized_rig(CMU, np.random.default_rng(2), clavicles_on=on)
        bj = rig.bone_joint.copy()
        bj[[rig.bone("LeftShoulder"), rig.bone("RightShoulder")]] = -1
        heads[on] = posed_heads(rig.rest, retarget(rig.rest, bj, joints, CMU, rig.fingers))
    spine = [rig.bone(n) for n in ("Hips", "Spine", "SpineMid", "Chest", "Neck", "Head")]
    np.testing.assert_allclose(heads["SpineMid"][:, spine], heads["Chest"][:, spine], atol=1e-9)
    h = heads["SpineMid"]
    axis = h[:, rig.bone("Chest")] - h[:, rig.bone("SpineMid")]
    want = _j(joints, "LeftArm") - _j(joints, "RightArm")
    full = np.linalg.norm(np.cross(axis, want), axis=-1) > 0.2 * np.linalg.norm(
        axis, axis=-1) * np.linalg.norm(want, axis=-1)  # where the twist is fully faded in
    assert full.sum() > 100
    got = h[:, rig.bone("LeftArm")] - h[:, rig.bone("RightArm")]
    err = _angle_deg(_perp(got, axis), _perp(want, axis))
    assert err[full].max() < 0.01


def test_real_clavicles_carry_the_chest_twist_with_or_without_a_chest_bone():
    """ReMoCap has real clavicle joints: the chest twist comes from their line, so a rig with
    the model's proportions reproduces the clavicles exactly; with no bone on the chest joint
    (Spine3 unmapped) the twist lands on the bone they hang from, which turns about its tail."""
    rng = np.random.default_rng(14)
    rig = remocap_rig(REMOCAP, rng)
    joints = random_poses(REMOCAP, remocap_offsets(REMOCAP) * 1.1, 50, rng, spread=0.4)
    heads = posed_heads(rig.rest, retarget(rig.rest, rig.bone_joint, joints, REMOCAP, rig.fingers))
    mapped = np.flatnonzero(rig.bone_joint >= 0)
    np.testing.assert_allclose(heads[:, mapped], joints[:, rig.bone_joint[mapped]], atol=1e-6)
    # a chest twisted +-20 deg about its neck segment, nothing mapped to it
    joints = chest_twist_poses(REMOCAP, remocap_offsets(REMOCAP) * 1.1, 50, rng, degrees=20.0,
                               spread=0.3, chest="Spine3", axis="Neck", rigid=())
    bj = rig.bone_joint.copy()
    bj[rig.bone("Spine3")] = -1
    heads = posed_heads(rig.rest, retarget(rig.rest, bj, joints, REMOCAP, rig.fingers))
    for name in ("LeftShoulder", "RightShoulder", "LeftArm", "RightHand"):
        err = np.linalg.norm(heads[:, rig.bone(name)] - _j(joints, name, REMOCAP), axis=-1)
        assert err.max() < 0.005, (name, err.max())  # without the twist: ~7 cm

# ---- bad input -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small():
    rig = cmu_rig(CMU, None)
    return rig, random_poses(CMU, cmu_offsets(CMU), 3, np.random.default_rng(9))


def test_bad_joints_are_refused(small):
    rig, joints = small
    with pytest.raises(ValueError, match=r"joints must have shape \(frames >= 1, 31, 3\)"):
        retarget(rig.rest, rig.bone_joint, joints[:, :30], CMU)
    with pytest.raises(ValueError, match=r"joints must have shape"):
        retarget(rig.rest, rig.bone_joint, joints[0], CMU)
    bad = joints.copy()
    bad[2, CMU.index("LeftHand"), 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf \(first at frame 2, joint 'LeftHand'\)"):
        retarget(rig.rest, rig.bone_joint, bad, CMU)


def test_bad_mapping_is_refused(small):
    rig, joints = small
    with pytest.raises(ValueError, match=r"bone_joint must have shape \(29,\)"):
        retarget(rig.rest, rig.bone_joint[:-1], joints, CMU)
    bj = rig.bone_joint.copy()
    bj[3] = 31
    with pytest.raises(ValueError, match=r"index out of range for bone 'LeftLeg': 31"):
        retarget(rig.rest, bj, joints, CMU)
    bj = rig.bone_joint.copy()
    bj[bj == 0] = -1
    with pytest.raises(ValueError, match=r"model root joint 'Hips'"):
        retarget(rig.rest, bj, joints, CMU)
    with pytest.raises(ValueError, match=r"up must be a finite non-zero"):
        retarget(rig.rest, rig.bone_joint, joints, CMU, up=(0, 0, 0))


def test_bad_rest_is_refused(small):
    rig, _ = small
    r = rig.rest
    parents = r.parents.copy()
    parents[1] = 5
    with pytest.raises(ValueError, match=r"parents must come before their children"):
        RigRest(r.bone_names, parents, r.heads, r.tails, r.rest_rotations)
    with pytest.raises(ValueError, match=r"heads must have shape \(29, 3\)"):
        RigRest(r.bone_names, r.parents, r.heads[:-1], r.tails, r.rest_rotations)
    with pytest.raises(ValueError, match=r"transposed"):
        RigRest(r.bone_names, r.parents, r.heads, r.tails, np.swapaxes(r.rest_rotations, 1, 2))
    with pytest.raises(ValueError, match=r"not a rotation"):
        RigRest(r.bone_names, r.parents, r.heads, r.tails, r.rest_rotations * 2.0)


def test_bad_finger_chains_are_refused(small):
    rig, joints = small
    with pytest.raises(ValueError, match=r"side must be one of"):
        FingerChain("middle", "thumb", (1,))
    with pytest.raises(ValueError, match=r"finger must be one of"):
        FingerChain("left", "toe", (1,))
    with pytest.raises(ValueError, match=r"bone index 99 out of range"):
        retarget(rig.rest, rig.bone_joint, joints, CMU, [FingerChain("left", "thumb", (99,))])
    with pytest.raises(ValueError, match=r"is not below"):
        retarget(rig.rest, rig.bone_joint, joints, CMU,
                 [FingerChain("left", "index", (rig.bone("LeftHandIndex1"), rig.bone("LeftHand")))])


def test_coincident_model_joints_are_skipped_in_noisy_output():
    # generated joints are not exact: LowerBack sits about 2 mm from Hips, not on it. A hips
    # bone with nothing mapped above it aims its tail up the spine, not at that noise.
    rng = np.random.default_rng(10)
    joints = random_poses(CMU, cmu_offsets(CMU), 60, rng)
    joints += rng.normal(size=joints.shape) * 0.002
    rig = stylized_rig(CMU, rng)
    bj = rig.bone_joint.copy()
    for name in ("Spine", "Chest", "Neck", "Head"):
        bj[rig.bone(name)] = -1
    mats = posed_matrices(rig.rest, retarget(rig.rest, bj, joints, CMU, rig.fingers))
    hips = rig.bone("Hips")
    err = _angle_deg(mats[:, hips, :3, 1], _j(joints, "Spine") - _j(joints, "Hips"))
    assert err.max() < 3.0
    # and a coincidence tolerance of zero makes it aim at the noise (the check above is real)
    mats0 = posed_matrices(rig.rest, retarget(rig.rest, bj, joints, CMU, rig.fingers,
                                              coincident_tol=0.0))
    assert _angle_deg(mats0[:, hips, :3, 1], _j(joints, "Spine") - _j(joints, "Hips")).max() > 30


def test_somof_body_only_skeleton():
    rng = np.random.default_rng(11)
    somof = preset("somof")
    rig = somof_rig(somof, rng)
    joints = random_poses(somof, somof_offsets(somof), 50, rng)
    heads = posed_heads(rig.rest, retarget(rig.rest, rig.bone_joint, joints, somof))
    for a, b, ja, jb in [("hips", "neck", "Pelvis", "Neck"), ("upperarm_l", "forearm_l",
                         "LeftShoulder", "LeftElbow"), ("forearm_r", "hand_r", "RightElbow",
                         "RightWrist"), ("thigh_l", "calf_l", "LeftHip", "LeftKnee"),
                         ("calf_r", "foot_r", "RightKnee", "RightAnkle"),
                         ("upperarm_r", "upperarm_l", "RightShoulder", "LeftShoulder")]:
        err = _angle_deg(heads[:, rig.bone(b)] - heads[:, rig.bone(a)],
                         _j(joints, jb, somof) - _j(joints, ja, somof))
        assert err.max() < 0.01, (a, b, err.max())  # the last: the neck turns the shoulder line


def test_the_rigs_own_rest_pose_gives_identity_rotations():
    rig = cmu_rig(CMU, np.random.default_rng(12))
    lift = np.array([0.3, -0.2, 1.0])
    joints = (rest_positions(CMU, cmu_offsets(CMU)) + lift)[None]
    res = retarget(rig.rest, rig.bone_joint, joints, CMU, rig.fingers)
    np.testing.assert_allclose(res.rotations, np.tile([1.0, 0, 0, 0], (1, rig.rest.num_bones, 1)),
                               atol=1e-12)
    root = rig.rest.rest_rotations[res.root_index]
    np.testing.assert_allclose(root @ res.root_location[0], lift, atol=1e-12)
