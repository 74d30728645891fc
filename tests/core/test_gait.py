"""The cleanup's planned steps (model_core/repairs/gait.py): a gliding body walks, a standing one stays."""
from __future__ import annotations

import numpy as np
import pytest

from model_core.research import metrics as M
from model_core.choreography import walking_actor
from model_core.config import CleanupConfig
from model_core.normalization import facing_direction
from model_core.research.prior_eval import knee_angles, step_rate
from model_core.repairs.cleanup import clean_reaction
from model_core.repairs.feet import _runs, leg_chains
from model_core.repairs.gait import FootPlan, cadence, heel_off, plan_steps, reach_drop
from model_core.rig.tracks import rate_limited_above

FPS = 30.0
ACTOR, SKEL = walking_actor(FPS)          # its frame 0 stands still; its feet give the floor
FEET = SKEL.indices(SKEL.feet)
LEGS = leg_chains(SKEL)
FLOOR = dict(zip(FEET.tolist(), np.percentile(ACTOR[:, FEET, 1], 2.0, axis=0).tolist()))


def planned_gait(x: np.ndarray):
    """The gait the default cleanup plans for motion x (the same floor as clean_reaction's)."""
    c = CleanupConfig()
    return plan_steps(x.copy(), LEGS, FLOOR, FPS, c.step_start_speed, c.step_adjust_distance, c.step_height)


def glide(speeds: np.ndarray, sideways: bool = False) -> np.ndarray:
    """The actor's standing pose carried along at speeds (m/s per frame): feet skate, legs still."""
    pose = ACTOR[0]
    forward = facing_direction(ACTOR[:1], SKEL)[0]
    direction = np.cross(forward, [0.0, 1.0, 0.0]) if sideways else forward
    travel = np.concatenate([[0.0], np.cumsum(speeds[1:] / FPS)])
    return pose[None] + travel[:, None, None] * direction


def foot_sliding(x: np.ndarray) -> float:
    return M.foot_sliding(x[:, FEET], height_threshold=0.05, speed_threshold=0.01).value


def knee_range(x: np.ndarray) -> float:
    knees = knee_angles(x, SKEL)
    return float((np.percentile(knees, 95, axis=0) - np.percentile(knees, 5, axis=0)).mean())


def test_a_gliding_body_walks_on_planted_feet():
    gliding = glide(np.full(120, 1.2))
    stepped = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(), FPS)
    locked = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(steps=False), FPS)
    # the old cleanup leaves the glide: no lead changes, straight legs, feet carried along the floor
    assert step_rate(locked, SKEL, FPS) == 0.0 and knee_range(locked) < 5.0
    foot_speed = np.linalg.norm(np.diff(locked[:, FEET][..., [0, 2]], axis=0), axis=-1) * FPS
    assert np.median(foot_speed) > 1.1
    # planned steps: about two a second at 1.2 m/s, as people walk; knees bend; no skating
    assert 1.3 <= step_rate(stepped, SKEL, FPS) <= 2.6, step_rate(stepped, SKEL, FPS)
    assert knee_range(stepped) > 20.0
    assert foot_sliding(stepped) < 0.5
    # the body still goes where the model sent it, on the floor, bones kept
    hips = SKEL.index(SKEL.root)
    np.testing.assert_allclose(stepped[:, hips, [0, 2]], locked[:, hips, [0, 2]], atol=1e-9)
    floor = np.percentile(ACTOR[:, FEET, 1], 2.0, axis=0)
    assert (stepped[:, FEET, 1] - floor).min() > -0.01
    mirror = SKEL.mirror_permutation
    for hip, knee, ankle, _ in LEGS:
        for a, b in ((hip, knee), (knee, ankle)):
            length = np.linalg.norm(stepped[:, a] - stepped[:, b], axis=-1)
            assert length.std() < 1e-3
            # both legs at the mean of the model's left and right bone (one person, one leg length)
            both = 0.5 * (np.linalg.norm(ACTOR[0, a] - ACTOR[0, b]) + np.linalg.norm(ACTOR[0, mirror[a]] - ACTOR[0, mirror[b]]))
            assert abs(length.mean() - both) < 1e-3


@pytest.mark.parametrize("speed", [0.5, 1.2])
def test_a_swing_leaves_and_meets_the_floor_smoothly(speed):
    # the planned ankle's height has no kick at lift-off or touchdown: its largest one-frame
    # change of vertical speed stays under 35 mm/frame^2 (the sine profile it replaced lifted
    # the ankle 37-62 mm in a swing's first frame: 48-66 mm/frame^2, a knee pop)
    for plan in planned_gait(glide(np.full(120, speed))):
        assert plan.steps >= 2
        height = plan.ankle[:, 1]
        assert np.abs(np.diff(height, 2)).max() < 0.035


def test_the_knee_does_not_stop_dead_when_the_heel_comes_up():
    # the rear foot's heel rises as the leg runs out of reach, eased in (heel_off's soft
    # zone, blended in behind the hip): at 0.8 m/s the knee's largest one-frame change of
    # velocity is 66 mm/frame^2 (the hard roll that switched on in a frame: 102)
    stepped = clean_reaction(glide(np.full(120, 0.8)), ACTOR, SKEL, CleanupConfig(), FPS)
    knees = [knee for _, knee, _, _ in LEGS]
    assert np.linalg.norm(np.diff(stepped[:, knees], 2, axis=0), axis=-1).max() < 0.08


def test_planted_feet_stay_put_and_knees_bend_forward():
    gliding = glide(np.full(120, 1.2))
    legs, floor = LEGS, FLOOR
    plans = planned_gait(gliding)
    stepped = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(), FPS)
    forward = facing_direction(ACTOR[:1], SKEL)[0]
    for (hip, knee, ankle, below), plan in zip(legs, plans):
        assert plan.steps >= 3 and plan.planted.mean() > 0.4
        toe = stepped[:, below[0]]
        for start, stop in _runs(plan.planted):
            if stop - start > 2:   # a planted toe does not move (the heel may roll up off it)
                assert np.ptp(toe[start:stop], axis=0).max() < 0.01
        # the knee is in front of the hip-ankle line, never bent backwards
        mid = 0.5 * (stepped[:, hip] + stepped[:, ankle])
        assert ((stepped[:, knee] - mid) @ forward > -0.01).all()

    # the model's feet often point down (raw toe pitch up to 68 degrees); planted, they stand
    # flat, as the actor's do: toe on its floor level, ankle on its own (heel raised only to reach)
    pointed = gliding.copy()
    for _, _, ankle, below in legs:
        toe = pointed[:, below[0]] - pointed[:, ankle]
        length = np.linalg.norm(toe, axis=-1, keepdims=True)
        ahead = toe * [1.0, 0.0, 1.0]
        ahead /= np.linalg.norm(ahead, axis=-1, keepdims=True)
        pointed[:, below[0]] = pointed[:, ankle] + length * (np.cos(1.05) * ahead + [0.0, -np.sin(1.05), 0.0])
    flat = clean_reaction(pointed, ACTOR, SKEL, CleanupConfig(), FPS)
    for (_, _, ankle, below), plan in zip(legs, planned_gait(pointed)):
        # (but on the last frame before a lift-off the leg may be out of reach even on its toes)
        assert np.percentile(np.abs(flat[plan.planted, below[0], 1] - floor[below[0]]), 90) < 0.01
        assert abs(np.median(flat[plan.planted, ankle, 1]) - floor[ankle]) < 0.01


def floating_lunge(frames: int = 90) -> np.ndarray:
    """The actor's standing pose as a raw model may stand: 4 cm above the floor, the left foot
    0.35 m behind, the right shin 5 cm short."""
    pose = ACTOR[0].copy()
    forward = facing_direction(ACTOR[:1], SKEL)[0]
    for _, knee, ankle, below in LEGS:
        foot = [ankle] + below
        if SKEL.joint_names[ankle].startswith("Left"):
            pose[foot] -= 0.35 * forward
        else:
            shin = pose[ankle] - pose[knee]
            pose[foot] -= 0.05 * shin / np.linalg.norm(shin)
    pose[:, 1] += 0.04
    return np.repeat(pose[None], frames, axis=0)


def test_a_floating_lunge_on_unequal_legs_stands_up_instead_of_crouching():
    out = clean_reaction(floating_lunge(), ACTOR, SKEL, CleanupConfig(), FPS)
    shins = [np.linalg.norm(out[:, ankle] - out[:, knee], axis=-1) for _, knee, ankle, _ in LEGS]
    np.testing.assert_allclose(shins[0], shins[1], atol=1e-6)      # one person, one shin length
    floor = np.array([FLOOR[j] for j in FEET.tolist()])
    assert np.abs((out[:, FEET, 1] - floor).min(axis=1)).max() < 0.01   # standing on the floor
    # the pelvis stays near its height (the old cleanup: 7 cm lower, the long leg bent to 0.88
    # of its reach to match the short one and the wide stance)
    root = SKEL.index(SKEL.root)
    assert ACTOR[0, root, 1] - out[:, root, 1].mean() < 0.04
    assert M.stance_leg_stretch(out, [leg[:3] for leg in LEGS]) > 0.93
    for hip, knee, ankle, _ in LEGS:
        stretch = np.linalg.norm(out[:, ankle] - out[:, hip], axis=-1) / (
            np.linalg.norm(out[:, knee] - out[:, hip], axis=-1) + shins[0])
        assert stretch.min() > 0.93


def test_a_standing_body_keeps_its_feet_and_a_stopping_one_ends_on_both():
    still = glide(np.zeros(60))
    kept = clean_reaction(still, ACTOR, SKEL, CleanupConfig(), FPS)
    assert np.abs(kept[:, FEET] - still[:, FEET]).max() < 0.01
    speeds = np.concatenate([np.full(40, 1.0), np.linspace(1.0, 0.0, 10), np.zeros(40)])
    stopped = clean_reaction(glide(speeds), ACTOR, SKEL, CleanupConfig(), FPS)
    end = stopped[-25:, FEET]
    assert np.ptp(end, axis=0).max() < 0.005                      # both feet down, still
    floor = np.percentile(ACTOR[:, FEET, 1], 2.0, axis=0)
    assert (end[-1, :, 1] - floor).max() < 0.03
    assert step_rate(stopped[:50], SKEL, FPS) > 0.5                # it walked before it stopped


@pytest.mark.parametrize("sideways", [False, True])
def test_cadence_grows_with_speed_and_steps_follow_any_direction(sideways):
    slow = clean_reaction(glide(np.full(120, 0.6), sideways), ACTOR, SKEL, CleanupConfig(), FPS)
    fast = clean_reaction(glide(np.full(120, 1.8), sideways), ACTOR, SKEL, CleanupConfig(), FPS)
    assert foot_sliding(slow) < 0.5 and foot_sliding(fast) < 0.5
    counts = [sum(p.steps for p in planned_gait(g))
              for g in (glide(np.full(120, 0.6), sideways), glide(np.full(120, 1.8), sideways))]
    assert counts[1] > counts[0] >= 4, counts
    assert cadence(1.8) > cadence(0.6)


def test_heel_off_keeps_the_toe_and_brings_the_ankle_into_reach():
    hip = np.array([[0.0, 0.9, 0.0]])
    ankle = np.array([[0.0, 0.08, -0.45]])                          # behind the hip, out of reach
    offsets = np.array([[[0.0, -0.06, 0.15]]])                      # the toe, ahead of the ankle
    reach = 0.88
    assert np.linalg.norm(ankle - hip) > reach
    new_ankle, new_offsets = heel_off(hip, ankle, offsets, reach, np.array([True]))
    np.testing.assert_allclose(new_ankle + new_offsets[:, 0], ankle + offsets[:, 0], atol=1e-9)
    assert abs(np.linalg.norm(new_ankle - hip) - reach) < 1e-9
    assert new_ankle[0, 1] > ankle[0, 1]                            # the heel came up
    same = heel_off(hip, ankle, offsets, reach, np.array([False]))  # a swinging foot: untouched
    np.testing.assert_array_equal(same[0], ankle)


def test_a_foot_keyed_on_the_floor_is_stepped_onto_its_key_in_time():
    gliding = glide(np.full(120, 1.2))
    free = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(), FPS)
    hip, knee, ankle, below = LEGS[0]
    floor = FLOOR
    planted = planned_gait(gliding)[0].planted
    runs = [(a, b) for a, b in _runs(planted) if a > 30 and b - a > 6]
    key_frame, joints = (runs[0][0] + runs[0][1]) // 2, [ankle] + below   # mid-stance, planted
    mask = np.zeros(gliding.shape[:2], dtype=bool)
    mask[key_frame, joints] = True
    targets = free.copy()
    targets[key_frame, joints] += [0.12, 0.0, 0.15]     # the animator puts the foot elsewhere
    keyed = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(), FPS, mask, targets, falloff=8)
    locked = clean_reaction(gliding, ACTOR, SKEL, CleanupConfig(steps=False), FPS, mask, targets, falloff=8)
    np.testing.assert_allclose(keyed[key_frame, joints], targets[key_frame, joints], atol=1e-6)
    assert keyed[key_frame, ankle, 1] - floor[ankle] < 0.01                  # on the floor
    around = keyed[key_frame - 3:key_frame + 4, ankle]
    assert np.linalg.norm(around - targets[key_frame, ankle], axis=-1).max() < 0.01
    drag = lambda x: np.linalg.norm(np.diff(x[key_frame - 3:key_frame + 4, ankle], axis=0), axis=-1).max()  # noqa: E731
    assert drag(keyed) < 0.003 < drag(locked)                               # not dragged to it


def test_a_skeleton_without_toes_steps_too():
    """3DPW's 13 joints (feet = ankles): the knees give the body's front, the ankles stand on the floor."""
    from model_core.skeleton import preset

    somof = preset("somof")
    names = {"Pelvis": "Hips", "LeftHip": "LeftUpLeg", "RightHip": "RightUpLeg", "LeftKnee": "LeftLeg",
             "RightKnee": "RightLeg", "LeftAnkle": "LeftFoot", "RightAnkle": "RightFoot", "Neck": "Neck",
             "LeftShoulder": "LeftArm", "RightShoulder": "RightArm", "LeftElbow": "LeftForeArm",
             "RightElbow": "RightForeArm", "LeftWrist": "LeftHand", "RightWrist": "RightHand"}
    pick = [SKEL.index(names[n]) for n in somof.joint_names]
    gliding, actor = glide(np.full(120, 1.2))[:, pick], ACTOR[:, pick]
    stepped = clean_reaction(gliding, actor, somof, CleanupConfig(), FPS)
    locked = clean_reaction(gliding, actor, somof, CleanupConfig(steps=False), FPS)
    feet = somof.indices(somof.feet)
    assert M.foot_sliding(stepped[:, feet], height_threshold=0.05, speed_threshold=0.01).value < 0.5
    carried = np.linalg.norm(np.diff(locked[:, feet][..., [0, 2]], axis=0), axis=-1) * FPS
    assert np.median(carried) > 1.1                    # the old cleanup's feet skate with the body
    lead = lambda x: np.ptp(((x[:, feet[0]] - x[:, feet[1]]) * facing_direction(ACTOR[:1], SKEL)[0]).sum(-1))  # noqa: E731
    assert lead(stepped) > 0.3 > lead(locked)          # the feet pass each other


def test_rate_limited_above_keeps_the_peaks_and_the_rate():
    need = np.array([0, 0, 0, 0, 0.3, 0.3, 0, 0, 0])                # by hand (the pin walk's envelope)
    np.testing.assert_allclose(rate_limited_above(need, 0.1), [0, 0, 0.1, 0.2, 0.3, 0.3, 0.2, 0.1, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    values = np.abs(rng.normal(size=300)) * (rng.random(300) < 0.05)   # sparse spikes
    above = rate_limited_above(values, 0.01)
    assert (above >= values - 1e-12).all() and np.abs(np.diff(above)).max() <= 0.01 + 1e-12
    assert above.max() == values.max()                       # the peak itself, not smoothed away
    ramp = np.linspace(0.0, 1.0, 200)                         # already within the rate: unchanged
    np.testing.assert_allclose(rate_limited_above(ramp, 0.01), ramp)
    np.testing.assert_array_equal(rate_limited_above(values, np.inf), values)
    # a rate per frame (the reach drop's, where the root's own step leaves room): by hand
    steps = np.array([0, 0.1, 0.1, 0.1, 0.05, 0.1, 0.1, 0.02, 0.1])      # entry 0 unused
    np.testing.assert_allclose(rate_limited_above(need, steps), [0, 0.05, 0.15, 0.25, 0.3, 0.3, 0.2, 0.18, 0.08])
    np.testing.assert_allclose(rate_limited_above(need, np.full(9, 0.1)), rate_limited_above(need, 0.1), atol=1e-12)


def test_the_pelvis_drops_for_reach_in_time_and_no_faster_than_its_setting():
    # both feet planted where they stand, except that for frames 40-79 the left one is planted
    # 0.4 m further out to its side: out of the straight leg's reach, so the pelvis comes down
    x = glide(np.zeros(120))
    forward = facing_direction(ACTOR[:1], SKEL)[0]
    plans = []
    for hip, knee, ankle, below in LEGS:
        target = x[:, ankle].copy()
        if SKEL.joint_names[ankle].startswith("Left"):
            outward = x[0, ankle] - x[0, hip]
            outward[1] = 0.0
            target[40:80] += 0.4 * outward / np.linalg.norm(outward)
        plans.append(FootPlan(target, x[:, below] - x[:, ankle, None], np.ones(len(x), bool),
                              np.repeat(forward[None], len(x), 0), 0))
    speed = CleanupConfig().reach_drop_speed
    drop, unlimited = reach_drop(x, LEGS, plans, FPS, speed), reach_drop(x, LEGS, plans, FPS)
    assert np.abs(np.diff(drop)).max() <= speed / FPS + 1e-9
    assert np.abs(np.diff(unlimited)).max() > 2 * speed / FPS        # 0.5 m/s
    assert unlimited[60] > 0.1
    # in time: never less than the unlimited drop, which puts the feet within reach when planted
    assert (drop >= unlimited - 1e-9).all()


def test_prior_eval_counts_how_often_feet_stop_not_only_how_the_stopped_ones_slide():
    """A glide faster than the contact rule's speed is never scored by foot sliding; the contact
    share says so (its feet never stop), and a slow glide is all contact, sliding at its speed."""
    from model_core.research.prior_eval import motion_stats

    fast, slow = glide(np.full(120, 0.5)), glide(np.full(120, 0.25))
    stepped = clean_reaction(fast, ACTOR, SKEL, CleanupConfig(), FPS)
    f, s, w = (motion_stats(x, SKEL, FPS) for x in (fast, slow, stepped))
    assert f.contact_share == 0.0 and np.isnan(f.foot_sliding)
    assert s.contact_share > 0.95 and abs(s.foot_sliding - 250.0 / FPS) < 0.1
    assert w.contact_share > 0.2 and w.foot_sliding < 1.0


def test_leg_bone_wobble_is_zero_for_a_rigid_body_and_reads_a_stretching_shin():
    from model_core.research.prior_eval import leg_bone_wobble

    rigid = glide(np.full(60, 1.0))
    assert leg_bone_wobble(rigid, SKEL) < 1e-9
    stretched = rigid.copy()
    foot, toe = SKEL.index("LeftFoot"), SKEL.index("LeftToeBase")
    drop = np.where(np.arange(60) % 2, 0.06, 0.0)[:, None]         # the left shin 6 cm longer every other frame
    stretched[:, [foot, toe], 1] -= drop
    # the shin varies by 30 mm on average around its median (either length, half the frames): 1 of 6 bones
    assert abs(leg_bone_wobble(stretched, SKEL) - 30.0 / 6) < 1.0


def test_a_released_lock_catches_up_with_a_foot_that_moved_on():
    """The lock eases out over as long as it takes to catch up with the foot's own track at
    about the release speed, counting how far that track moves on during the ease (sized from
    the gap at the release alone, the demo's foot caught up at 145 mm/frame after a key)."""
    from model_core.repairs.feet import _eased_peak, _lock_eases

    n, blend, max_step = 90, 4, 0.04
    track = np.zeros((n, 1, 3))
    # creeping 6 mm/frame while planted (held at the mean: 87 mm behind at the release), then
    # walking off at 30 mm/frame, below the release speed
    track[:, 0, 0] = np.concatenate([0.006 * np.arange(30), 0.174 + 0.03 * np.arange(1, n - 29)])
    planted = np.zeros(n, dtype=bool)
    planted[:30] = True
    (_, ease_out), = _lock_eases(track, [0], planted, blend, max_step)
    flat, spot = track[:, :, [0, 2]], track[:30, :, [0, 2]].mean(axis=0)
    gap_alone = max(blend, int(np.ceil(1.5 * np.linalg.norm(flat[29] - spot) / max_step)) - 1)
    assert _eased_peak(flat, spot, 29, 1, gap_alone, n) > 1.5 * max_step + 0.01
    assert _eased_peak(flat, spot, 29, 1, ease_out, n) <= 1.5 * max_step + 1e-9
    assert _eased_peak(flat, spot, 29, 1, ease_out - 1, n) > 1.5 * max_step   # the fewest frames
