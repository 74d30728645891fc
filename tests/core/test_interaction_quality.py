"""Interaction metrics on constructed motion whose answer is known, and the report on one real clip."""
from __future__ import annotations

import numpy as np
import pytest

from model_core.research import interaction_quality as iq
from model_core.skeleton import CMU_REST_OFFSETS_M, preset, rest_positions

SKEL = preset("cmu")
FPS = 30.0


def standing(frames: int = 30) -> np.ndarray:
    """The cmu rest pose (facing +Z, left on +X), its lowest foot joint 3 cm over y = 0, held."""
    pose = rest_positions(SKEL, CMU_REST_OFFSETS_M)
    pose[:, 1] -= pose[SKEL.indices(SKEL.feet), 1].min() - 0.03
    return np.repeat(pose[None], frames, axis=0)


def travelling(velocity: tuple[float, float, float], frames: int = 60, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The standing body carried rigidly at `velocity` (m/s) from `start`."""
    t = np.arange(frames)[:, None, None] / FPS
    return standing(frames) + np.asarray(start) + t * np.asarray(velocity)


def joints_below(name: str) -> list[int]:
    """The joint and every joint under it."""
    j = SKEL.index(name)
    return [j] + [k for k in range(SKEL.num_joints) if SKEL.descends(k, j)]


# ---- geometry ----------------------------------------------------------------------------------
def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = rng.normal(size=(4, 50, 3))
    got = iq.segment_distance(p1, q1, p2, q2)
    s = np.linspace(0, 1, 401)
    a = p1[:, None] + s[None, :, None] * (q1 - p1)[:, None]
    b = p2[:, None] + s[None, :, None] * (q2 - p2)[:, None]
    brute = np.linalg.norm(a[:, :, None] - b[:, None], axis=-1).min(axis=(1, 2))
    assert np.all(got <= brute + 1e-9)
    np.testing.assert_allclose(got, brute, atol=5e-3)
    # parallel and crossing segments
    o = np.zeros(3)
    up, x = np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
    assert iq.segment_distance(o, up, x, x + up) == pytest.approx(1.0)
    assert iq.segment_distance(np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]),
                               np.array([0, 0, -1.0]), np.array([0, 0, 1.0])) == pytest.approx(0.0)


def test_pelvis_facing_of_the_rest_pose_is_plus_z_and_turns_with_the_body():
    np.testing.assert_allclose(iq.pelvis_facing(standing(2), SKEL), [[0, 0, 1]] * 2, atol=1e-9)
    np.testing.assert_allclose(iq.pelvis_facing(iq.turn(standing(2), 90.0), SKEL), [[1, 0, 0]] * 2, atol=1e-9)


def test_mirror_twice_is_the_clip_and_keeps_the_body_facing_forward():
    walk = travelling((0.3, 0, 1.0))
    back = iq.mirror(iq.mirror(walk, SKEL), SKEL)
    np.testing.assert_allclose(back, walk)
    m = iq.mirror(walk, SKEL)
    # the mirrored left foot is where the right foot was, reflected; the body still faces +Z
    np.testing.assert_allclose(m[:, SKEL.index("LeftFoot")], walk[:, SKEL.index("RightFoot")] * [-1, 1, 1])
    np.testing.assert_allclose(iq.pelvis_facing(m, SKEL), iq.pelvis_facing(walk, SKEL), atol=1e-9)
    assert iq.backwards_share(m, SKEL, FPS) == 0.0


def test_turn_rotates_about_the_pivot_and_full_turns_are_identity():
    walk = travelling((0, 0, 1.0), start=(2.0, 0, 3.0))
    np.testing.assert_allclose(iq.turn(walk, 360.0), walk, atol=1e-9)
    turned = iq.turn(walk, 90.0)
    root = SKEL.index("Hips")
    np.testing.assert_allclose(turned[0, root, [0, 2]], walk[0, root, [0, 2]], atol=1e-9)   # the pivot stays
    step = turned[-1, root] - turned[0, root]
    np.testing.assert_allclose(step / np.linalg.norm(step), [1, 0, 0], atol=1e-9)          # +Z went to +X


# ---- the metrics -------------------------------------------------------------------------------
def test_clearance_is_negative_when_one_body_walks_through_the_other():
    reactor = standing(60) + [0, 0, 1.0]
    actor = travelling((0, 0, 1.2), 60)          # passes z = 1 at frame 25
    assert iq.torso_clearance(reactor, actor, SKEL) == pytest.approx(-2 * iq.TORSO_RADIUS, abs=1e-6)
    assert iq.torso_clearance(reactor, actor, SKEL) < 0


def test_clearance_of_bodies_side_by_side_is_their_gap_minus_two_radii():
    actor = standing(10)
    reactor = standing(10) + [1.0, 0, 0]      # the rest pose's spine leans a few mm sideways: 1 m within 1 mm
    assert iq.torso_clearance(reactor, actor, SKEL, radius=0.1) == pytest.approx(0.8, abs=1e-3)
    assert iq.torso_clearance(reactor, actor, SKEL) == pytest.approx(1.0 - 2 * iq.TORSO_RADIUS, abs=1e-3)
    ahead = standing(10) + [0, 0, 3.0]
    assert iq.torso_clearance(ahead, actor, SKEL) == pytest.approx(3.0 - 2 * iq.TORSO_RADIUS, abs=5e-3)


def test_backwards_share_is_one_for_a_body_walking_backwards_and_zero_forwards():
    assert iq.backwards_share(travelling((0, 0, -1.2)), SKEL, FPS) == 1.0
    assert iq.backwards_share(travelling((0, 0, 1.2)), SKEL, FPS) == 0.0
    # sideways-forward at 60 degrees off the facing still counts as forward
    assert iq.backwards_share(travelling((1.0, 0, 0.58)), SKEL, FPS) == 0.0
    # turned bodies: the facing comes from the hips, not the world axes
    assert iq.backwards_share(iq.turn(travelling((0, 0, -1.2)), 90.0), SKEL, FPS) == 1.0
    assert np.isnan(iq.backwards_share(travelling((0, 0, -0.5)), SKEL, FPS))   # never fast


def test_backwards_share_counts_only_the_fast_frames():
    slow_back = travelling((0, 0, -0.4), 40)
    fast_fwd = travelling((0, 0, 1.5), 20) + (slow_back[-1] - standing(1)[0]) + [0, 0, 1.5 / FPS]
    motion = np.concatenate([slow_back, fast_fwd])
    assert iq.backwards_share(motion, SKEL, FPS) == 0.0


def test_toe_yaw_is_small_for_straight_feet_and_90_for_toes_turned_out():
    still = standing(30)
    assert iq.toe_pelvis_yaw(still, SKEL, FPS) < 10.0    # the rest pose's toes point 5-7 degrees out
    turned = still.copy()
    for side in ("Left", "Right"):
        ankle = SKEL.index(f"{side}Foot")
        toe = joints_below(f"{side}ToeBase")
        turned[:, toe] = iq.turn(still[:, toe], 90.0, pivot=still[0, ankle])
    assert iq.toe_pelvis_yaw(turned, SKEL, FPS) == pytest.approx(90.0, abs=8.0)
    # the whole body turned: toes and pelvis together, the yaw between them unchanged
    assert iq.toe_pelvis_yaw(iq.turn(turned, 37.0), SKEL, FPS) == pytest.approx(iq.toe_pelvis_yaw(turned, SKEL, FPS))


def test_toe_yaw_needs_planted_feet():
    assert np.isnan(iq.toe_pelvis_yaw(travelling((0, 0, 1.5)), SKEL, FPS))      # feet slide at 1.5 m/s
    high = standing(30) + [0, 0.5, 0]
    assert np.isnan(iq.toe_pelvis_yaw(high, SKEL, FPS, levels=iq.foot_floor_levels(standing(30), SKEL)))


def test_wrist_step_finds_a_one_frame_pop_and_compares_with_the_actor():
    reactor = standing(30)
    reactor[10:, joints_below("RightHand")] += [0, 0.2, 0]        # the wrist jumps 20 cm in one frame
    assert iq.wrist_step(reactor, SKEL) == pytest.approx(0.2)
    actor = travelling((0, 0, 0.9), 30)                          # every joint steps 3 cm a frame
    assert iq.largest_step(actor) == pytest.approx(0.03)
    assert iq.wrist_step_ratio(reactor, actor, SKEL) == pytest.approx(0.2 / 0.03)
    assert np.isnan(iq.wrist_step_ratio(reactor, standing(30), SKEL))   # beside a held pose: no scale


def test_lowest_foot_is_relative_to_the_actors_floor():
    actor = standing(30)
    assert iq.lowest_foot(actor, actor, SKEL) == pytest.approx(0.0, abs=1e-9)
    assert iq.lowest_foot(actor + [0, 0.1, 0], actor, SKEL) == pytest.approx(0.1)
    assert iq.lowest_foot(actor - [0, 0.25, 0], actor, SKEL) == pytest.approx(-0.25)
    # a walker whose feet lift on a third of the frames: the median is the planted height
    walker = actor.copy()
    walker[::3, SKEL.indices(SKEL.feet)] += [0, 0.2, 0]
    assert iq.lowest_foot(walker, actor, SKEL) == pytest.approx(0.0, abs=1e-9)


def test_idle_root_speed_reads_the_last_five_seconds():
    moving = travelling((0, 0, 1.5), 90)
    still = np.repeat(moving[-1:], 150, axis=0)
    assert iq.idle_root_speed(np.concatenate([moving, still]), SKEL, FPS) == pytest.approx(0.0, abs=1e-9)
    t = np.arange(150) / FPS
    rocking = still + (0.04 * np.sin(2 * np.pi * t))[:, None, None] * [1.0, 0, 0]   # +-4 cm at 1 Hz
    want = 0.04 * 2 * np.pi * np.cos(np.pi / 4)                  # the median of |A w cos| over a cycle
    # 30 samples a cycle: the median falls between two of them (cos 36 and 48 degrees)
    assert iq.idle_root_speed(np.concatenate([moving, rocking]), SKEL, FPS) == pytest.approx(want, rel=0.08)


def test_mean_acceleration_of_a_constant_acceleration():
    t = np.arange(40)[:, None, None] / FPS
    motion = standing(40) + 0.5 * 3.0 * t ** 2 * np.array([0, 0, 1.0])          # 3 m/s^2 forward
    assert iq.mean_acceleration(motion) == pytest.approx(3.0 / FPS ** 2 * 1000.0, rel=1e-6)
    assert iq.mean_acceleration(standing(10)) == 0.0


def arm_forward(motion: np.ndarray, frames: slice) -> np.ndarray:
    """The right arm swung from the T-pose's sideways to straight ahead on `frames`."""
    out = motion.copy()
    arm = joints_below("RightArm")
    shoulder = SKEL.index("RightArm")
    out[frames, arm] = iq.turn(motion[frames, arm], 90.0, pivot=motion[0, shoulder])
    return out


def test_hand_out_sees_an_arm_reaching_forward_only():
    actor = arm_forward(standing(30), slice(10, 20))
    out = iq.hand_out(actor, SKEL)
    assert not out[:, 0].any()                                   # the left arm stays out to the side
    np.testing.assert_array_equal(np.flatnonzero(out[:, 1]), np.arange(10, 20))


def test_hand_distance_while_the_actors_hand_is_out():
    actor = arm_forward(standing(30), slice(10, 20))
    from model_core.repairs.timing import palm_centres

    # a reactor facing the actor 1.5 m ahead, whose left palm is 5 cm from the actor's out palm
    reactor = iq.turn(standing(30), 180.0) + [0, 0, 1.5]
    shift = palm_centres(actor, SKEL)[:, 1] + [0, 0, 0.05] - palm_centres(reactor, SKEL)[:, 0]
    reactor[:, joints_below("LeftHand")] += shift[:, None]
    assert iq.hand_distance_out(reactor, actor, SKEL) == pytest.approx(0.05)
    assert np.isnan(iq.hand_distance_out(reactor, standing(30), SKEL))       # the actor's hand is never out


def test_still_pose_picks_a_frame_where_nothing_moves():
    motion = np.concatenate([travelling((0, 0, 1.0), 20), np.repeat(travelling((0, 0, 1.0), 20)[-1:], 10, 0),
                             travelling((0, 0, 1.0), 20) + 2.0])
    assert 20 <= iq.still_pose(motion, SKEL, FPS) <= 28   # frames 20-29 repeat frame 19


def test_metrics_are_the_same_on_the_mirrored_and_turned_clip():
    actor = travelling((0, 0, 1.0), 60)
    reactor = standing(60) + [0.9, 0, 1.0]
    reactor = arm_forward(reactor, slice(20, 40))
    clip = iq.Clip("c", actor, FPS, partner=reactor)
    base = iq.motion_metrics(reactor, clip, SKEL, raw=reactor)
    for v in iq.variants(clip, SKEL)[1:]:
        got = iq.motion_metrics(v.partner, v, SKEL, raw=v.partner)
        for key, want in base.items():
            assert got[key] == pytest.approx(want, abs=1e-6, nan_ok=True), (v.name, key)


# ---- the report on real data -------------------------------------------------------------------
def test_report_runs_on_a_real_held_out_clip(cmu_single_dir, tmp_path):
    import torch

    from model_core.checkpoint import load_checkpoint
    from model_core.settings import STARTER

    if not STARTER.exists():
        pytest.skip(f"the starter checkpoint {STARTER} is absent")
    (tmp_path / "002_02.bvh").symlink_to(cmu_single_dir / "bvh" / "002_02.bvh")   # the held-out walk alone
    model = load_checkpoint(STARTER)
    clips = iq.held_out_clips(model.skeleton, float(model.fps), seconds=2.0, solo_root=tmp_path,
                              trials=(("walk", "2_2"),), still_from=None, with_variants=False, demo=False,
                              take=tmp_path / "no pair here")
    assert [c.name for c in clips] == ["walk 002_02"] and len(clips[0].actor) == 60
    before = torch.get_num_threads()
    torch.set_num_threads(1)          # a shared 2-core machine: one thread is the fastest
    try:
        rows = iq.interaction_report(model, clips, seeds=(0,), file=None)
    finally:
        torch.set_num_threads(before)
    assert [r.motion for r in rows] == ["real (the actor)", "seed 0"]
    real, generated = rows[0].metrics, rows[1].metrics
    for key in ("backwards", "toe_yaw", "wrist_step", "wrist_ratio", "floor", "floor_raw", "acceleration"):
        assert np.isfinite(real[key]) and np.isfinite(generated[key]), key
    assert np.isfinite(generated["clearance"]) and np.isfinite(generated["accel_ratio"])
    assert real["backwards"] == 0.0                    # the real walker walks forward
    assert "| walk 002_02 | seed 0 |" in iq.markdown(rows)
