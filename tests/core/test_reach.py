"""Pinned wrists reached with the arm's bones kept (model_core.repairs.reach), and through the pipeline."""
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from model_core.repairs.reach import APPROACH_SPEED, arm_chains, reach_pins, step_toward_pins
from model_core.skeleton import preset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_sampler import standing_pose  # noqa: E402

SKEL = preset("cmu")
FPS = 30.0


def _arm_lengths(x, arm):
    s, e, w = arm
    return np.linalg.norm(x[:, e] - x[:, s], axis=-1), np.linalg.norm(x[:, w] - x[:, e], axis=-1)


def _far_pin(frames: int):
    """A standing body with a human-size right arm, its wrist pinned 1.2 m ahead on frames 60-90."""
    pose = standing_pose()
    arms = arm_chains(SKEL, body_only=False)
    right = arms[1]
    pose[right[1]] = pose[right[0]] + [-0.05, -0.28, 0.05]              # an arm of human size,
    pose[right[2]] = pose[right[1]] + [0.0, -0.02, 0.25]                # the elbow bent
    x = np.repeat(pose[None], frames, axis=0)
    mask = np.zeros(x.shape[:2], dtype=bool)
    mask[60:91, right[2]] = True
    targets = np.zeros_like(x)
    targets[:, right[2]] = x[:, right[0]] + [0.0, -0.1, 1.2]
    return x, arms, mask, targets


def test_a_far_pin_is_reached_by_walking_over_with_the_arm_bones_kept():
    """The right wrist pinned 1.2 m in front of a standing body on frames 60-90 of 150: the body
    walks over at the approach pace (0.67 m in 1.3 s), the arm bends onto the pin, its bones keep
    their lengths."""
    x, arms, mask, targets = _far_pin(150)
    right = arms[1]
    walked = step_toward_pins(x, arms, mask, targets, FPS, 8)
    out = reach_pins(walked, arms, mask, targets, falloff=8)
    np.testing.assert_allclose(out[60:91, right[2]], targets[60:91, right[2]], atol=1e-6)
    for before, after in zip(_arm_lengths(x, right), _arm_lengths(out, right)):
        np.testing.assert_allclose(after, before, atol=1e-6)
    shift = walked[:, SKEL.index(SKEL.root)] - x[:, SKEL.index(SKEL.root)]
    assert np.abs(shift[:, 1]).max() == 0.0                               # on the floor plane
    assert np.linalg.norm(np.diff(shift, axis=0), axis=-1).max() <= 1.001 * APPROACH_SPEED / FPS
    assert np.linalg.norm(shift[:3], axis=-1).max() < 1e-9                # far from the pin: untouched
    np.testing.assert_allclose(walked - walked[:, :1], x - x[:, :1], atol=1e-12)   # the body moves as a whole


def test_the_body_walks_back_from_a_released_pin_no_faster_than_its_cap():
    """The same far pin: without a cap the body walks back at the approach pace; with one (the
    sampler's root speed bound) it walks back at the cap, and nothing changes up to the end of
    the pin's eased frames."""
    x, arms, mask, targets = _far_pin(300)
    root = SKEL.index(SKEL.root)
    free = step_toward_pins(x, arms, mask, targets, FPS, 8)
    cap = np.full(len(x), 0.008)                                              # 0.24 m/s
    capped = step_toward_pins(x, arms, mask, targets, FPS, 8, release=(root, cap))
    step = lambda m: np.linalg.norm(np.diff(m[:, root], axis=0), axis=-1)  # noqa: E731
    assert step(free)[98:].max() > 0.9 * APPROACH_SPEED / FPS               # the walk back, uncapped
    np.testing.assert_array_equal(capped[:99], free[:99])                   # the pin and its easing
    assert step(capped)[98:].max() <= 0.008 + 1e-9
    assert np.linalg.norm(capped[-1] - x[-1], axis=-1).max() < 1e-9        # back where it stood
    np.testing.assert_allclose(capped - capped[:, :1], x - x[:, :1], atol=1e-12)   # as a whole


def test_keyed_poses_and_unpinned_clips_are_left_alone():
    """A key holds the shoulder too: the key's, not the arm's, so nothing moves."""
    x = np.repeat(standing_pose()[None], 30, axis=0)
    arms = arm_chains(SKEL, body_only=False)
    mask = np.zeros(x.shape[:2], dtype=bool)
    targets = x + [0.0, 0.0, 2.0]
    np.testing.assert_array_equal(step_toward_pins(x, arms, mask, targets, FPS, 8), x)
    mask[10] = True                                                       # a whole keyed pose
    np.testing.assert_array_equal(step_toward_pins(x, arms, mask, targets, FPS, 8), x)
    np.testing.assert_array_equal(reach_pins(x, arms, mask, targets, 8), x)


def test_a_handshake_pin_through_the_pipeline_keeps_the_forearm(starter, cmu_pair_dir):
    """The starter's right wrist pinned on the CMU actor's right wrist over the handshake (frames
    20-50): met exactly, and the forearm keeps one length (it stretched to 0.38-0.55 m before)."""
    from model_core.research import quality as Q
    from model_core.pipeline import PipelineConfig, ReactionPipeline, ReactionRequest
    from model_core.sampler import Constraints

    actor, _ = Q.cmu_pair(SKEL, starter.fps, cmu_pair_dir)
    rw = SKEL.index(SKEL.right_wrist)
    mask = np.zeros(actor.shape[:2], dtype=bool)
    mask[20:51, rw] = True
    sampler = dataclasses.replace(starter.config.sampler, steps=8)
    out = ReactionPipeline(starter, sampler, PipelineConfig(seed=0, device="cpu"))(
        ReactionRequest(actor, starter.fps, Constraints(mask, actor.copy())))[0]
    assert np.linalg.norm(out[20:51, rw] - actor[20:51, rw], axis=-1).max() < 1e-4
    elbow = SKEL.index(SKEL.right_arm[1])
    forearm = np.linalg.norm(out[:, rw] - out[:, elbow], axis=-1)
    assert np.ptp(forearm) < 0.005, (forearm.min(), forearm.max())
    assert forearm.max() < 0.3


def test_the_reactor_does_not_dash_away_from_a_released_handshake_pin(starter):
    """The right wrist pinned on the demo actor's right hand over frames 90-140 (the hand then
    goes back to the actor's side): after the pin and its easing, the raw and the cleaned
    reactor's root moves no faster than 1.5x the actor's fastest (0.34 m/s); before the cap
    the raw one dashed 1 m back at 2.4 m/s (81 mm/frame)."""
    from model_core.choreography import handshake_actor
    from model_core.config import CleanupConfig
    from model_core.pipeline import PipelineConfig, ReactionPipeline, ReactionRequest
    from model_core.sampler import Constraints

    actor, _ = handshake_actor(starter.fps, 6.0)
    rw, root = SKEL.index(SKEL.right_wrist), SKEL.index(SKEL.root)
    mask = np.zeros(actor.shape[:2], dtype=bool)
    mask[90:141, rw] = True
    request = ReactionRequest(actor, starter.fps, Constraints(mask, actor.copy()))
    sampler = dataclasses.replace(starter.config.sampler, method="dpmpp2m", steps=5)
    floor_step = lambda x: np.linalg.norm(np.diff(x[:, root][:, [0, 2]], axis=0), axis=-1)  # noqa: E731
    limit = max(1.5 * floor_step(actor).max(), sampler.relocation_speed / starter.fps) + 1e-3
    elbow = SKEL.index(SKEL.right_arm[1])
    for cleanup in (CleanupConfig(enabled=False), None):
        out = ReactionPipeline(starter, sampler, PipelineConfig(seed=0, device="cpu"), cleanup=cleanup)(request)[0]
        assert np.linalg.norm(out[90:141, rw] - actor[90:141, rw], axis=-1).max() < 1e-4
        assert floor_step(out)[149:].max() <= limit, (cleanup, floor_step(out)[149:].max(), limit)
    # cleaned (bones kept), while the pin holds its pace is the pin's: the hand withdraws faster
    # than a body walks over and the forearm stretches 33 mm on frames 122-124 (60 with the actor's
    # pace capping it there)
    forearm = np.linalg.norm(out[:, rw] - out[:, elbow], axis=-1)
    assert np.ptp(forearm) < 0.036, (forearm.min(), forearm.max())


@pytest.fixture(scope="module")
def starter():
    path = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints" / "remos_cmu_starter.pt"
    if not path.exists():
        pytest.skip(f"starter checkpoint {path} is not present")
    from model_core.checkpoint import load_checkpoint
    return load_checkpoint(path)


def test_a_pin_below_the_arms_reach_is_reached_by_bending_the_knees():
    """The right wrist of a standing body pinned 4 cm lower than its arm reaches on frames 30-50
    of 80 (the demo actor's hanging hand): the cleanup lowers the body, no faster than its reach
    drop speed, and its leg IK bends the knees with the feet on the floor, so the pin is met with
    the forearm's length kept (it stretched 24 mm before)."""
    from model_core.config import CleanupConfig
    from model_core.repairs.cleanup import clean_reaction

    pose = standing_pose()
    for shoulder, elbow, wrist in arm_chains(SKEL, body_only=False):   # human-size arms, both (bones are
        pose[elbow] = pose[shoulder] + [0.0, -0.28, 0.03]               # kept mirrored)
        pose[wrist] = pose[elbow] + [0.0, -0.25, 0.03]
    x = np.repeat(pose[None], 80, axis=0)
    mask = np.zeros(x.shape[:2], dtype=bool)
    mask[30:51, wrist] = True
    reach = 0.98 * (np.hypot(0.28, 0.03) + np.hypot(0.25, 0.03))
    targets = np.zeros_like(x)
    targets[:, wrist] = pose[shoulder] + [0.0, -(reach + 0.04), 0.06]
    actor = x + [0.0, 0.0, 1.0]                                    # the same floor
    cfg = CleanupConfig()
    out = clean_reaction(x, actor, SKEL, cfg, FPS, mask, targets, falloff=8)
    assert np.linalg.norm(out[mask] - targets[mask], axis=-1).max() < 1e-4
    forearm = np.linalg.norm(out[:, wrist] - out[:, elbow], axis=-1)
    assert np.ptp(forearm) < 1e-3, (forearm.min(), forearm.max())
    root = SKEL.index(SKEL.root)
    drop = out[0, root, 1] - out[:, root, 1]        # (the crude pose's straight legs drop a little anyway)
    assert drop[30:51].min() > 0.03 and np.abs(drop[-3:]).max() < 1e-3
    assert np.abs(np.diff(out[:, root, 1])).max() <= 1.05 * cfg.reach_drop_speed / FPS
    feet = SKEL.indices(SKEL.feet)
    ankles = [j for j in feet if SKEL.joint_names[SKEL.parents[j]] not in SKEL.feet]
    np.testing.assert_allclose(out[:, ankles], x[:, ankles], atol=2e-3)   # planted where they stood
    # (the crude pose's toes point sideways: the planted feet turn in toward the facing, on the floor)
    np.testing.assert_allclose(out[:, feet, 1], x[:, feet, 1], atol=2e-3)
    knee = SKEL.parents[SKEL.index(SKEL.feet[0])]
    hip = SKEL.parents[knee]
    bend = lambda y: np.linalg.norm(y[:, feet[0]] - y[:, hip], axis=-1)   # noqa: E731
    assert (bend(out)[30:51] < bend(out)[0] - 0.015).all()                # the knees bend
