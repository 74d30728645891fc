"""BVH reading/writing, forward kinematics and positions -> channels, on the real CMU take."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bvh_variants import chain_bvh

from model_core.motion.bvh import (
    CMU_UNIT_M, BvhError, format_bvh, forward_kinematics, joint_positions_for, motion_from_positions,
    parse_bvh, read_bvh, write_bvh,
)
from model_core.rotations import euler_to_matrix, matrix_to_euler
from model_core.skeleton import preset


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _bone_dirs(pos: np.ndarray, skel) -> np.ndarray:
    pairs = [(j, p) for j, p in enumerate(skel.parents) if p >= 0 and np.linalg.norm(skel.offsets[j]) > 1e-9]
    v = np.stack([pos[:, j] - pos[:, p] for j, p in pairs], 1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_reads_the_real_cmu_file(cmu_pair_dir):
    m = read_bvh(cmu_pair_dir / "a.bvh")
    sk = m.skeleton
    assert m.num_frames == 304 and m.motion.shape == (304, 96)
    assert abs(m.fps - 120.0) < 0.01
    assert sk.num_joints == 38 and sum(not e for e in sk.end_sites) == 31
    np.testing.assert_array_equal(sk.offsets[sk.index("LeftUpLeg")], [1.37959, -1.78713, 0.86582])
    np.testing.assert_array_equal(sk.offsets[sk.index("LeftHandIndex1End")], [0.57306, 0.0, 0.0])
    np.testing.assert_array_equal(sk.offsets[sk.index("LThumbEnd")], [0.58181, 0.0, 0.58181])
    assert sk.parents[sk.index("HeadEnd")] == sk.index("Head")
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert sk.channels[sk.index("LeftArm")] == ("Zrotation", "Yrotation", "Xrotation")
    np.testing.assert_array_equal(m.motion[1, :6], [9.2465, 17.8507, 15.8856, -174.26, 6.9835, -176.849])


def test_round_trip_is_exact(cmu_pair_dir, tmp_path):
    m = read_bvh(cmu_pair_dir / "b.bvh")
    write_bvh(tmp_path / "out" / "b.bvh", m)
    back = read_bvh(tmp_path / "out" / "b.bvh")
    assert back.skeleton.names == m.skeleton.names
    assert back.skeleton.parents == m.skeleton.parents
    assert back.skeleton.channels == m.skeleton.channels
    assert back.skeleton.end_sites == m.skeleton.end_sites
    np.testing.assert_array_equal(back.skeleton.offsets, m.skeleton.offsets)
    np.testing.assert_array_equal(back.motion, m.motion)
    assert back.frame_time == m.frame_time
    assert format_bvh(back) == format_bvh(m)


def test_fk_matches_a_hand_computed_frame(cmu_pair_dir):
    path = cmu_pair_dir / "a.bvh"
    m = read_bvh(path)
    frame = 100
    lines = path.read_text().splitlines()
    row = [float(v) for v in lines[lines.index("MOTION") + 3 + frame].split()]
    # Hips -> LowerBack -> Spine -> Spine1 -> LeftShoulder -> LeftArm -> LeftForeArm -> LeftHand,
    # offsets copied from the file, channel columns counted in the file (Hips has 6, others 3).
    chain = [(36, [0, 0, 0]), (39, [-0.02031, 2.24248, -0.18900]), (42, [0.08342, 2.24689, -0.03799]),
             (54, [0, 0, 0]), (57, [3.47537, 0.55866, -0.72348]), (60, [5.38154, 0, 0]),
             (63, [3.33312, 0, 0])]
    pos = np.array(row[0:3])
    rot = _rot("Z", row[3]) @ _rot("Y", row[4]) @ _rot("X", row[5])
    for col, offset in chain:
        pos = pos + rot @ np.array(offset, dtype=float)
        rot = rot @ _rot("Z", row[col]) @ _rot("Y", row[col + 1]) @ _rot("X", row[col + 2])
    fk, glob = forward_kinematics(m, rotations=True)
    np.testing.assert_allclose(fk[frame, m.skeleton.index("LeftHand")], pos, atol=1e-9)
    np.testing.assert_allclose(glob[frame, m.skeleton.index("LeftHand")], rot, atol=1e-12)
    scaled = forward_kinematics(m, scale=CMU_UNIT_M)
    np.testing.assert_allclose(scaled, fk * CMU_UNIT_M)


SYNTHETIC = """HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT Arm
  {
    OFFSET 0 0 1
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT Slider
    {
      OFFSET 9 9 9
      CHANNELS 4 Zrotation Xposition Yposition Zposition
      End Site
      {
        OFFSET 0 0 2
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 0 0 0 0 0 0 0 0 0 9 9 9
1 2 3 90 90 0 0 90 0 0 5 0 0
"""


def test_other_channel_orders_and_position_channels_on_a_child():
    m = parse_bvh(SYNTHETIC)
    assert m.skeleton.names == ("Root", "Arm", "Slider", "SliderEnd")
    fk = forward_kinematics(m)
    # Frame 1 by hand: Root = Rx(90) Ry(90) at (1,2,3); Arm local = Rx(90); Slider's position
    # channels (5,0,0) replace its offset (9,9,9).
    np.testing.assert_allclose(fk[1], [[1, 2, 3], [2, 2, 3], [2, 7, 3], [2, 7, 1]], atol=1e-12)
    np.testing.assert_allclose(fk[0], [[0, 0, 0], [0, 0, 1], [9, 9, 10], [9, 9, 12]], atol=1e-12)
    back = parse_bvh(format_bvh(m))
    assert back.skeleton.channels == m.skeleton.channels
    np.testing.assert_array_equal(back.motion, m.motion)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_inverse_for_every_order(order):
    rng = np.random.default_rng(1)
    angles = np.concatenate([rng.uniform(-180, 180, (200, 3)), [[30, 90, 20], [-40, -90, 10]]])
    rot = euler_to_matrix(angles, order)
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(rot, order), order), rot, atol=1e-9)
    # R = R_c1 @ R_c2 @ R_c3 in the listed order
    a = angles[0]
    np.testing.assert_allclose(rot[0], _rot(order[0], a[0]) @ _rot(order[1], a[1]) @ _rot(order[2], a[2]),
                               atol=1e-12)


def test_the_pair_shares_one_world(cmu_pair_dir):
    a = read_bvh(cmu_pair_dir / "a.bvh")
    b = read_bvh(cmu_pair_dir / "b.bvh")
    pa, pb = forward_kinematics(a), forward_kinematics(b)
    roots = np.linalg.norm(pa[:, 0] - pb[:, 0], axis=-1)
    assert 34.5 < roots[1] < 35.5 and roots[150] < 14.0 < roots[-1]
    rh = a.skeleton.index("RightHand")
    hands = np.linalg.norm(pa[:, rh] - pb[:, rh], axis=-1)
    assert int(np.argmin(hands)) == 124 and 6.5 < hands[124] < 6.8


def test_joint_positions_for_the_cmu_preset(cmu_pair_dir):
    m = read_bvh(cmu_pair_dir / "a.bvh")
    skel = preset("cmu")
    pos = joint_positions_for(skel, m, CMU_UNIT_M)
    full = forward_kinematics(m, CMU_UNIT_M)
    assert pos.shape == (304, 31, 3)
    for name in ("Hips", "LeftHandIndex1End", "RThumbEnd", "RightToeBase"):
        np.testing.assert_array_equal(pos[:, skel.index(name)], full[:, m.skeleton.index(name)])
    assert abs(pos[1, 0, 1] - 17.8507 * CMU_UNIT_M) < 1e-9
    with pytest.raises(BvhError, match="Spine2"):
        joint_positions_for(preset("remocap"), m)


def test_motion_from_positions_reproduces_bone_directions(cmu_pair_dir):
    a = read_bvh(cmu_pair_dir / "a.bvh")
    b = read_bvh(cmu_pair_dir / "b.bvh")
    target = forward_kinematics(b, CMU_UNIT_M)  # other proportions than a's template
    out = motion_from_positions(a.skeleton, target, CMU_UNIT_M, b.frame_time)
    fk = forward_kinematics(out, CMU_UNIT_M)
    assert _angles_deg(_bone_dirs(fk, a.skeleton), _bone_dirs(target, a.skeleton)).max() < 0.5
    np.testing.assert_allclose(fk[:, 0], target[:, 0], atol=1e-9)
    # Same skeleton: positions come back exactly; the written file reads back to the same FK.
    same = forward_kinematics(motion_from_positions(a.skeleton, forward_kinematics(a, CMU_UNIT_M),
                                                    CMU_UNIT_M), CMU_UNIT_M)
    np.testing.assert_allclose(same, forward_kinematics(a, CMU_UNIT_M), atol=1e-9)
    reread = forward_kinematics(parse_bvh(format_bvh(out)), CMU_UNIT_M)
    np.testing.assert_array_equal(reread, fk)


def test_motion_from_model_joints_only(cmu_pair_dir):
    a = read_bvh(cmu_pair_dir / "a.bvh")
    skel = preset("cmu")
    full = forward_kinematics(read_bvh(cmu_pair_dir / "b.bvh"), CMU_UNIT_M)
    keep = [a.skeleton.index(n) for n in skel.joint_names]
    target = np.full_like(full, np.nan)
    target[:, keep] = full[:, keep]  # HeadEnd, toe ends, LThumb, LeftFingerBase unknown
    fk = forward_kinematics(motion_from_positions(a.skeleton, target, CMU_UNIT_M), CMU_UNIT_M)
    assert np.isfinite(fk).all()
    checked = 0
    for j, p in enumerate(skel.parents):
        if p < 0:
            continue
        c, q = a.skeleton.index(skel.joint_names[j]), a.skeleton.index(skel.joint_names[p])
        want, got = full[:, c] - full[:, q], fk[:, c] - fk[:, q]
        if np.linalg.norm(want, axis=-1).min() < 1e-6:  # zero-length (LHipJoint on Hips)
            continue
        ang = _angles_deg(want / np.linalg.norm(want, axis=-1, keepdims=True),
                          got / np.linalg.norm(got, axis=-1, keepdims=True))
        assert ang.max() < 0.5, skel.joint_names[j]
        checked += 1
    assert checked == 24  # every model bone but the six zero-length ones


def test_motion_from_positions_with_branching_offsets():
    text = """HIERARCHY
ROOT Pelvis
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT L
  {
    OFFSET 1 -0.5 0
    CHANNELS 3 XrotatION Zrotation Yrotation
    End Site
    {
      OFFSET 0 -4 0.5
    }
  }
  JOINT R
  {
    OFFSET -1 -0.5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -4 0.5
    }
  }
  JOINT Up
  {
    OFFSET 0 3 0.2
    CHANNELS 3 Yrotation Zrotation Xrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.1
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
"""
    template = parse_bvh(text)
    rng = np.random.default_rng(3)
    frames = 50
    motion = np.concatenate([rng.normal(size=(frames, 3)), rng.uniform(-170, 170, (frames, 12))], 1)
    src = type(template)(template.skeleton, 0.1, motion)
    target = forward_kinematics(src, 0.5)
    fk = forward_kinematics(motion_from_positions(template.skeleton, target, 0.5), 0.5)
    assert _angles_deg(_bone_dirs(fk, template.skeleton), _bone_dirs(target, template.skeleton)).max() < 0.5
    np.testing.assert_allclose(fk, target, atol=1e-8)


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(BvhError, match="does not exist"):
        read_bvh(tmp_path / "missing.bvh")
    truncated = SYNTHETIC.rsplit("\n", 2)[0] + "\n"
    with pytest.raises(BvhError, match="expected 2 frames x 13 channels"):
        parse_bvh(truncated)
    with pytest.raises(BvhError, match="unknown channel 'Wrotation'"):
        parse_bvh(SYNTHETIC.replace("Yrotation Xrotation Zrotation", "Wrotation Xrotation Zrotation"))
    with pytest.raises(BvhError, match="no MOTION"):
        parse_bvh("HIERARCHY ROOT a { OFFSET 0 0 0 }")


def test_deep_hierarchies_are_refused_when_read_and_written_without_recursion():
    """A 1500-deep chain: the reader refuses it in one line (before any sampling); the writer has no
    recursion to run out of (it used to die with RecursionError after sampling)."""
    from model_core.motion.bvh import MAX_DEPTH, BvhMotion, BvhSkeleton

    with pytest.raises(BvhError, match=f"nested {MAX_DEPTH + 1} deep"):
        parse_bvh(chain_bvh(1500))
    shallow = parse_bvh(chain_bvh(MAX_DEPTH - 1))
    again = parse_bvh(format_bvh(shallow)).skeleton
    assert again.names == shallow.skeleton.names and again.parents == shallow.skeleton.parents
    names = tuple(f"j{k}" for k in range(1500))
    deep = BvhMotion(BvhSkeleton(names, tuple(range(-1, 1499)), np.tile([0.0, 1.0, 0.0], (1500, 1)),
                                 (("Zrotation", "Yrotation", "Xrotation"),) * 1500, (False,) * 1500),
                     1 / 30, np.zeros((2, 4500)))
    text = format_bvh(deep)
    assert text.count("JOINT ") == 1499 and text.count("}") == 1500


def test_a_utf8_bom_is_read(tmp_path):
    plain = chain_bvh(3)
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + plain.encode())
    assert read_bvh(path).skeleton.names == parse_bvh(plain).skeleton.names
