"""Clean motion by construction: metrics, contact cleanup, and the starter on real actors.

The starter tests use few DDIM steps (fast, noisier than the default 50) and the targets of
the issue, loosened only where noted; the replacement-only sampler this replaced failed every
one of them (root steps 10x the actor's, feet 4-6 cm under the floor, keys snapping).
"""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from model_core.research import metrics as M
from model_core.research import quality as Q
from model_core.config import CleanupConfig
from model_core.model import interaction_masks
from model_core.repairs.cleanup import clean_reaction
from model_core.repairs.join import continue_from
from model_core.rig.solve import ease_to_targets, two_bone_ik
from model_core.pipeline import PipelineConfig, ReactionPipeline, ReactionRequest
from model_core.sampler import Constraints
from model_core.settings import GenerationSettings, make_pipeline
from model_core.skeleton import preset

STARTER = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints" / "remos_cmu_starter.pt"
SKEL = preset("cmu")
STEPS = 8


# ---- metrics ----------------------------------------------------------------------------
def test_step_acceleration_floor_and_key_metrics_by_hand():
    x = np.zeros((6, 2, 3))
    x[:, 0, 0] = [0, 0.01, 0.02, 0.03, 0.13, 0.14]           # one 0.1 m jump between frames 3 and 4
    assert np.allclose(M.frame_steps(x)[:, 0], [0.01, 0.01, 0.01, 0.1, 0.01])
    # accelerations of joint 0: 0, 0, 0.09, 0.09 (m); joint 1 still: mean over both = 45 mm / 2
    assert M.mean_acceleration(x) == pytest.approx(1000 * 0.18 / 8)
    assert M.key_step(x, [1], radius=1) == pytest.approx(10.0)
    assert M.key_step(x, [4], radius=1) == pytest.approx(100.0)
    feet = np.zeros((4, 1, 3))
    feet[:, 0, 1] = [0.1, 0.08, 0.05, 0.1]
    fp = M.floor_penetration(feet, np.array([0.1]))
    assert fp.max_depth == pytest.approx(50.0) and fp.fraction_over_1cm == pytest.approx(0.5)
    assert M.floor_height(feet[:, :, :], percentile=0)[0] == pytest.approx(0.05)


def test_closest_approach_by_hand():
    """Roots compared on the floor plane only; any wrist against any wrist; minima averaged over seeds."""
    actor = np.zeros((3, 3, 3))                          # joints: root, left wrist, right wrist
    actor[:, 1] = [0.3, 1.0, 0.0]
    actor[:, 2] = [-0.3, 1.0, 0.0]
    reactor = np.zeros((2, 3, 3, 3))
    reactor[..., 0, :] = [[[0, 5, 2.0], [0, 0, 1.0], [0, 0, 1.5]], [[0, 0, 3.0], [0, 0, 2.0], [0, 0, 1.0]]]
    reactor[:, :, 1] = reactor[:, :, 0] + [0.3, 1.0, -0.2]
    reactor[:, :, 2] = reactor[:, :, 0] + [-0.3, 1.0, -0.4]   # the closer hand
    root, hands = M.closest_approach(reactor, actor, 0, np.array([1, 2]))
    assert root == pytest.approx(1000.0)                  # seeds' minima 1.0 m and 1.0 m; height ignored
    assert hands == pytest.approx(600.0)                  # 1.0 - 0.4 m on both seeds


def test_two_bone_ik_reaches_keeps_lengths_and_knee_direction():
    hip, knee, ankle = np.array([0, 1.0, 0]), np.array([0, 0.55, 0.1]), np.array([0, 0.1, 0.0])
    target = np.array([0.05, 0.25, 0.1])
    new_knee, new_ankle = two_bone_ik(hip, knee, ankle, target)
    assert np.allclose(new_ankle, target, atol=1e-6)
    assert np.linalg.norm(new_knee - hip) == pytest.approx(np.linalg.norm(knee - hip))
    assert np.linalg.norm(new_ankle - new_knee) == pytest.approx(np.linalg.norm(ankle - knee))
    assert new_knee[2] > 0.1                                  # still bends forward
    far_knee, far_ankle = two_bone_ik(hip, knee, ankle, np.array([0, -2.0, 0]))
    reach = np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
    assert np.linalg.norm(far_ankle - hip) == pytest.approx(reach, abs=1e-4)  # straight toward it


def test_ease_to_targets_is_exact_on_keys_and_smooth_beside_them():
    x = np.zeros((30, 1, 3))
    mask = np.zeros((30, 1), bool)
    mask[15] = True
    targets = np.zeros((30, 1, 3))
    targets[15, 0, 0] = 0.5
    out = ease_to_targets(x, mask, targets, falloff=8)
    assert out[15, 0, 0] == 0.5 and out[5, 0, 0] == 0 and out[25, 0, 0] == 0
    assert np.abs(np.diff(out[:, 0, 0])).max() < 0.5 * np.pi / 2 / 9 + 1e-6   # raised cosine slope
    snapped = ease_to_targets(x, mask, targets, falloff=0)
    assert np.abs(np.diff(snapped[:, 0, 0])).max() == 0.5


def test_ease_after_a_long_run_of_keys_falls_off_as_after_one_key():
    """16 keyed frames with one residual, then free frames: the residual fades over the falloff
    with the same raised cosine as after a single key, not held and then dropped in a few frames
    (the continuation of a clip keyed on its first 16 frames jumped there)."""
    x = np.zeros((40, 1, 3))
    targets = np.zeros((40, 1, 3))
    targets[:, 0, 0] = 0.3
    run, single = np.zeros((40, 1), bool), np.zeros((40, 1), bool)
    run[:16], single[15] = True, True
    after_run = ease_to_targets(x, run, targets, falloff=8)[15:, 0, 0]
    after_one = ease_to_targets(x, single, targets, falloff=8)[15:, 0, 0]
    np.testing.assert_allclose(after_run, after_one, atol=1e-12)
    assert after_run[0] == 0.3 and after_run[9:].max() == 0
    slope = 0.3 * np.pi / 2 / 9
    assert np.abs(np.diff(after_run)).max() < slope + 1e-9
    # two keys with different residuals: between them a weighted mean, never beyond either
    two = np.zeros((40, 1), bool)
    two[[10, 14]] = True
    targets[14, 0, 0] = -0.3
    between = ease_to_targets(x, two, targets, falloff=8)[10:15, 0, 0]
    assert between[0] == 0.3 and between[-1] == -0.3 and np.all(np.diff(between) < 0)


# ---- cleanup on real motion ---------------------------------------------------------------
@pytest.fixture(scope="module")
def pair(cmu_pair_dir):
    return Q.cmu_pair(SKEL, 30.0, cmu_pair_dir)


def test_a_continuation_steps_on_from_the_known_frames_and_keeps_its_own_motion():
    """continue_from: known frames met; the first free frame is the last known one plus its
    velocity; the root's floor-plane offset is carried to the end, the rest eases out."""
    rng = np.random.default_rng(0)
    n, joints, known, falloff = 24, 5, 8, 6
    walk = np.cumsum(np.full((n, joints, 3), 0.01) * (1, 0, 0.5), axis=0) + rng.normal(0, 0.1, (1, joints, 3))
    goals = walk.copy()
    estimate = walk + (0.3, 0.05, -0.2) + rng.normal(0, 0.02, (1, joints, 3))  # elsewhere, and posed a bit apart
    estimate += 0.01 * np.arange(n)[:, None, None] * (0, 0, 1)                 # ... and 10 mm/frame faster
    out = continue_from(estimate[None], known, goals, falloff, root=0)[0]
    np.testing.assert_allclose(out[:known], goals[:known])
    np.testing.assert_allclose(out[known], 2 * goals[known - 1] - goals[known - 2], atol=1e-12)
    # the velocity carries on too: the next step is near the known one's (the raised cosine's
    # first frame lets a few mm of the pose offset through), not the network's own 10 mm faster
    known_step = goals[known - 1] - goals[known - 2]
    assert np.abs(out[known + 1] - out[known] - known_step).max() < 0.006
    steps = np.linalg.norm(np.diff(out, axis=0), axis=-1)
    assert steps.max() < 0.05                                 # no dash back to the network's spot
    carried = out[known + falloff:] - estimate[known + falloff:]
    # past the falloff: the network's own motion, shifted on the floor plane by the root's offset
    np.testing.assert_allclose(carried, np.broadcast_to(carried[:1, :1], carried.shape), atol=1e-12)
    assert abs(carried[0, 0, 1]) < 1e-12 and abs(carried[0, 0, 0] + 0.3) < 0.05
    np.testing.assert_allclose(continue_from(estimate[None], 0, goals, falloff, 0)[0], estimate)
    # with a relocation pace the carried offset shrinks by that much a frame: the body walks over
    walked = continue_from(estimate[None], known, goals, falloff, root=0, relocation_step=0.02)[0]
    np.testing.assert_allclose(walked[:known + 1], out[:known + 1], atol=1e-12)
    sizes = np.linalg.norm((walked - estimate)[known + falloff:, 0, [0, 2]], axis=-1)
    np.testing.assert_allclose(-np.diff(sizes), 0.02, atol=1e-9)


def test_cleanup_grounds_plants_feet_and_keeps_bones_on_a_damaged_real_walk(pair):
    actor, reactor = pair
    rng = np.random.default_rng(0)
    damaged = reactor.copy()
    damaged[..., 1] -= 0.05                                   # sunk 5 cm into the actor's floor
    damaged += 0.004 * rng.normal(size=damaged.shape)         # jitter: feet slide, bones wobble
    cleaned = clean_reaction(damaged, actor, SKEL, CleanupConfig(), 30.0)
    before, after = Q.score(damaged, actor, SKEL), Q.score(cleaned, actor, SKEL)
    real = Q.score(reactor, actor, SKEL)
    assert before.floor_max_depth > 40 and after.floor_max_depth <= 10
    assert after.foot_sliding <= real.foot_sliding < before.foot_sliding
    assert after.bone_std < 1.0 < before.bone_std
    assert after.acceleration <= 1.5 * real.acceleration < before.acceleration
    off = clean_reaction(damaged, actor, SKEL, CleanupConfig(enabled=False), 30.0)
    np.testing.assert_array_equal(off, damaged)


# ---- the starter on the issue's actors ----------------------------------------------------
@pytest.fixture(scope="module")
def starter():
    if not STARTER.exists():
        pytest.skip(f"starter checkpoint {STARTER} is not present")
    from model_core.checkpoint import load_checkpoint
    return load_checkpoint(STARTER)


@pytest.fixture(scope="module")
def actors(starter, cmu_pair_dir):
    return {c.name.split()[0]: c for c in Q.test_actors(SKEL, starter.fps, cmu_pair_dir)}


@pytest.mark.parametrize("clip", ["CMU", "10"])
def test_no_seam_jitter_sliding_or_floor_penetration(starter, actors, clip):
    c, real = actors[clip], actors["CMU"].reactor
    out = Q.pipeline_generator(starter)(c.actor, 0)
    got, own, ref = Q.score(out, c.actor, SKEL), Q.score(c.actor, c.actor, SKEL), Q.score(real, c.actor, SKEL)
    # seams: no one-frame root step stands out from both neighbours (the replacement-only
    # sampler's seams were 0.26-0.50 m steps between steps of ~30 mm)
    assert got.root_step_spike <= 0.5 * own.root_step_max, (got, own)
    # the issue's speed bound. Before the root's speed was bounded by the windows' own
    # (sampler.bound_root_speed), their disagreement on where the reactor stands made the
    # cross-fade carry it round the ping-pong actor at 2.4x the actor's top speed
    assert got.root_step_max <= 1.5 * own.root_step_max, (got, own)
    assert got.joint_step_p99 <= 1.5 * own.joint_step_p99, (got, own)
    assert got.acceleration <= 1.5 * ref.acceleration, (got, ref)
    assert got.foot_sliding <= ref.foot_sliding, (got, ref)
    assert got.floor_max_depth <= 10.0
    # it stands on its legs, not in a crouch: as the real partner does (stance leg 97.7 % of its
    # reach; 96.2-96.5 before the cleanup gave both legs one length and drew a floating wide
    # stance in), or at least at the demo test's 96 % (the crouch it guards against was 94.3-94.7;
    # the held-out single-person walkers stand at 95.1 %, `python -m model_core.research.prior_eval`)
    stance, real_stance = Q.posture(out, SKEL)["stance_leg_pct"], Q.posture(real, SKEL)["stance_leg_pct"]
    assert stance >= min(real_stance - 1.0, 96.0), (stance, real_stance)


def test_demo_actor_has_no_seams_and_no_crouch(starter, actors):
    c, real = actors["demo"], actors["CMU"].reactor
    out = Q.pipeline_generator(starter)(c.actor, 0)
    got, own = Q.score(out, c.actor, SKEL), Q.score(c.actor, c.actor, SKEL)
    assert got.joint_step_p99 <= 1.5 * own.joint_step_p99, (got, own)
    # the issue's bound: the real partner's sliding (2.1 mm/frame; the uncleaned sampler 6-22)
    ref = Q.score(real, actors["CMU"].actor, SKEL)
    assert got.floor_max_depth <= 10.0 and got.foot_sliding <= ref.foot_sliding, (got, ref)
    # the raw reactor floats 5 cm in a wide stance on shins 7 cm unequal; the cleanup used to
    # lower it into a crouch to plant both feet (stance leg 94.7 %, pelvis 9 cm down)
    assert Q.posture(out, SKEL)["stance_leg_pct"] >= 96.0


def test_demo_reactor_moves_no_faster_than_the_issue_bound_in_any_seed(starter, actors):
    """The product's settings (DPM-Solver++, 5 steps), seeds 0-3: the demo actor is slow (12 mm/frame),
    and windows that each place the reactor farther away as it approaches would walk it off at
    21 mm/frame where a one-frame pace lets a root's jitter pass for speed, or where the cleanup
    raises the pelvis at 0.4 m/s."""
    c = actors["demo"]
    limit = 1.5 * Q.score(c.actor, c.actor, SKEL).root_step_max
    generate = Q.pipeline_generator(starter)
    fastest = max(Q.score(generate(c.actor, seed), c.actor, SKEL).root_step_max for seed in range(4))
    assert fastest <= limit, (fastest, limit)


def _pipeline(starter, seed=0, variations=1, **over):
    sampler = dataclasses.replace(starter.config.sampler, steps=STEPS, **over)
    return ReactionPipeline(starter, sampler, PipelineConfig(variations=variations, seed=seed, device="cpu"))


def test_inbetween_keys_from_another_motion_are_met_without_a_snap(starter, actors):
    c = actors["CMU"]
    base = _pipeline(starter)(ReactionRequest(c.actor, starter.fps))[0]
    frames = [len(c.actor) // 3, 2 * len(c.actor) // 3]
    keys = Q.raised_arm_keys(base, SKEL, frames)
    assert np.linalg.norm(keys[frames] - base[frames], axis=-1).max() > 0.3   # far from the model's pose
    out = _pipeline(starter)(ReactionRequest(c.actor, starter.fps, Constraints.keyframes(frames, keys)))[0]
    assert np.linalg.norm(out[frames] - keys[frames], axis=-1).max() < 0.01
    assert M.key_step(out, frames) <= 1.5 * M.frame_steps(c.actor).max() * 1000


def test_contact_guidance_brings_hands_together_and_keeps_bones(starter, actors):
    c = actors["CMU"]
    wrists = SKEL.indices([SKEL.left_wrist, SKEL.right_wrist])
    default = starter.config.sampler.contact_guidance
    runs = {g: _pipeline(starter, variations=2, contact_guidance=g)(ReactionRequest(c.actor, starter.fps))
            for g in (0.0, default)}
    off = runs[0.0]
    a_flag, r_flag = interaction_masks(torch.as_tensor(c.actor[None, :, SKEL.body_indices]).expand(2, -1, -1, -1),
                                       torch.as_tensor(off[:, :, SKEL.body_indices]), SKEL,
                                       starter.config.sampler.contact_threshold)
    contact = ((r_flag.sum(-1) > 0) & (a_flag.sum(-1) > 0)).numpy()
    assert contact.sum() >= 10            # enough frames to measure on (13 of 152 here, 18 before the
                                          # cleanup gave mirror bones one length: the left forearm 2 cm shorter)

    def hand_distance(x):
        d = np.linalg.norm(x[:, :, wrists][:, :, :, None] - c.actor[None, :, wrists][:, :, None], axis=-1)
        return d.min(axis=(-1, -2))[contact].mean()

    assert hand_distance(runs[default]) <= 0.8 * hand_distance(off)
    assert M.bone_length_std(runs[default], Q.body_bones_full(SKEL)) <= 5.0


def test_inbetween_rows_meet_the_keys_on_every_test_actor(starter):
    """What `python -m model_core quality` prints for the keys, at the product's settings."""
    rows = Q.inbetween_rows(make_pipeline(starter, GenerationSettings(device="cpu")), SKEL, starter.fps)
    assert len(rows) == 3
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        error, (step, limit) = float(cells[1]), cells[2].rstrip(")").split(" (")
        assert error < 10.0 and float(step) > 0 and float(limit) > 0, row
    # `quality --reaction-strength` reaches these rows too (the starter stores 0.5)
    other = Q.inbetween_rows(make_pipeline(starter, GenerationSettings(reaction_strength=1.0, device="cpu")),
                             SKEL, starter.fps)
    assert other != rows


def test_keys_with_locked_contacts_keep_the_knee_from_snapping(starter):
    """`quality`'s in-between rows with "Plan steps" off, at the add-on's sampler: every joint's
    step near a key within 1.5x the actor's largest (the demo's knee snapped straight at 100.8
    against 90.8 with hard IK on the locked foot). Beside the demo actor the first key raises the
    reactor's arm 60 degrees; eased over the falloff alone its index tip stepped 98.9 mm/frame
    against 90.8, and with `sampler.key_ease_speed` the arm comes down at a person's pace (79)."""
    locked = dataclasses.replace(starter.config.cleanup, steps=False)
    sampler = dataclasses.replace(starter.config.sampler, method="dpmpp2m", steps=5)
    pipe = ReactionPipeline(starter, sampler, PipelineConfig(device="cpu"), cleanup=locked)
    rows = Q.inbetween_rows(pipe, SKEL, starter.fps)
    assert len(rows) == 3
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        step, limit = cells[2].rstrip(")").split(" (")
        assert float(cells[1]) < 0.1 and float(step) <= float(limit), row


def test_pin_rows_meet_the_pin_and_walk_back_within_the_bound(starter):
    """What `quality` prints for a right wrist pinned on the actor's over the middle third (the
    add-on's sampler): the pin met, the root within its bound once the pin is over, the forearm kept."""
    rows = Q.pin_rows(make_pipeline(starter, GenerationSettings(device="cpu")), SKEL, starter.fps)
    assert len(rows) == 3
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        (step, limit), forearm = cells[3].rstrip(")").split(" ("), float(cells[4])
        assert float(cells[2]) < 0.1 and float(step) <= float(limit) and forearm < 5.0, row
