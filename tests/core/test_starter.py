"""The shipped starter checkpoint loads and samples plausible reactions."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from model_core.checkpoint import load_checkpoint
from model_core.choreography import handshake_actor
from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
from model_core.motion.resample import resample
from model_core.sampler import ReactionSampler

CHECKPOINTS = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints"
STARTER = CHECKPOINTS / "remos_cmu_starter.pt"
STARTER_V1 = CHECKPOINTS / "remos_cmu_starter_v1.pt"
STARTER_V2 = CHECKPOINTS / "remos_cmu_starter_v2.pt"
STARTER_V3 = CHECKPOINTS / "remos_cmu_starter_v3.pt"
STARTER_V31 = CHECKPOINTS / "remos_cmu_starter_v31.pt"
STARTER_V32 = CHECKPOINTS / "remos_cmu_starter_v32.pt"


@pytest.fixture(scope="module")
def starter():
    return load_checkpoint(STARTER)


def plausible(reactor: np.ndarray, actor: np.ndarray, skeleton) -> None:
    assert np.isfinite(reactor).all()
    bones = [(j, p) for j, p in enumerate(skeleton.parents) if p >= 0]
    lengths = np.array([[np.linalg.norm(f[j] - f[p]) for j, p in bones] for f in reactor])
    # bones keep their length (m) in the raw output, roughly: v3's foot-toe bone drifts by up
    # to 5 cm (std) on the pair's parting (MODEL_CARD.md); the pipeline's cleanup restores them
    assert lengths.std(axis=0).max() < 0.06
    height = reactor[:, :, 1].max(axis=1) - reactor[:, :, 1].min(axis=1)
    assert 1.0 < np.median(height) < 2.0                        # a standing person
    gap = np.linalg.norm(reactor[:, 0, [0, 2]] - actor[:, 0, [0, 2]], axis=-1)
    assert 0.2 < np.median(gap) < 3.0                           # near the actor, not on it


def on_the_floor(reactor: np.ndarray, actor: np.ndarray, skeleton) -> None:
    """The reactor's feet are on the actor's floor (floor-relative windows).

    A sampler that lost the model's window origin puts the reactor about a metre off; the
    raw output floats or sinks by up to about 20 cm on a procedural actor (MODEL_CARD.md),
    which the pipeline's cleanup grounds.
    """
    feet = skeleton.indices(skeleton.feet)
    low = lambda p: np.median(p[:, feet, 1].min(axis=1))
    assert abs(low(reactor) - low(actor)) < 0.2, (low(reactor), low(actor))


def test_starter_metadata(starter):
    assert starter.skeleton.name == "cmu" and starter.fps == 30.0 and starter.window == 24
    assert starter.checkpoint_extra["train"]["stages"].keys() == {"body", "hand"}
    # v3: a single-person motion prior, a "no actor" input, floor-relative windows, the body
    # fed to the network relative to its root, fine-tuned with a stronger acceleration loss
    assert starter.config.data.origin == "first_frame_ground" and set(starter.null_actor) == {"body", "hand"}
    assert starter.checkpoint_extra["train"]["solo_train_windows"] > 10000
    assert starter.config.model.root_relative and starter.config.loss.acceleration == 20.0
    # v3.1: v3's body stage continued with half the pair windows played backwards
    assert starter.config.data.time_reverse == 0.5
    # v3.2: v3.1 split into 2 heads of 32, retrained, then its body given a single-person phase again
    assert starter.config.model.heads == 2
    # v12: v3.2's body continued with the feet in the window's input and output (v9), a 400x bone
    # loss (v9), the foot velocity loss (v10), then a share of windows with known frames clean
    # in the network's input (v12), so that windows sampled one after another continue the clip
    m = starter.config.model
    assert m.window_feet and m.foot_velocity and m.known_frames == 0.5 and starter.config.loss.bone == 400.0
    chain, record = [], starter.checkpoint_extra["train"]
    while "fine_tuned_from" in record:
        chain.append(record["fine_tuned_from"]["path"])
        record = record["fine_tuned_from"]["train"]
    assert [Path(p).parent.name for p in chain[:3]] == ["cmu_starter_v10_foot_steps", "cmu_starter_v9_window_feet_bone400",
                                                        "cmu_starter_v9_window_feet"]
    assert chain[3].endswith("remos_cmu_starter.pt")                 # v3.2, shipped under that name then
    sampler = starter.config.sampler
    assert sampler.long_clips == "continue" and sampler.continue_context == 8
    assert sampler.relocation_speed == 0.45 and (sampler.reaction_strength, sampler.hand_reaction_strength) == (0.5, 1)


def test_the_previous_starters_stay_loadable_by_path():
    v32 = load_checkpoint(STARTER_V32)
    assert v32.config.model.heads == 2 and not v32.config.model.known_frames
    assert v32.config.sampler.long_clips == "fused" and v32.config.sampler.relocation_speed == 0.45
    assert v32.checkpoint_extra["train"]["pretrain_steps"] == 1500
    v31 = load_checkpoint(STARTER_V31)
    assert v31.config.model.heads == 4 and v31.config.data.time_reverse == 0.5
    assert v31.checkpoint_extra["train"]["fine_tuned_from"]["path"].endswith("remos_cmu_starter_v3.pt")


def _moves_in(model, actor: np.ndarray) -> float:
    """Metres the reactor's root walks toward the actor's first-frame root in one raw window (2 seeds)."""
    cfg = dataclasses.replace(model.config.sampler, steps=20)
    out = ReactionSampler(model, cfg, device="cpu").run(actor, variations=2, seed=0).run_to_end()
    root = model.skeleton.index(model.skeleton.root)
    gap = lambda r: np.linalg.norm((r - actor[0, root])[:, [0, 2]], axis=-1)   # noqa: E731
    return float(np.mean(gap(out[:, 0, root]) - gap(out[:, -1, root])))


def test_the_starter_walks_in_once_on_an_actor_who_stands(starter):
    """v3 learned from one take that only approaches: it walked in 0.3 m in any window, here
    beside the demo actor standing with its hand out (so overlapping windows averaged to a
    reactor that kept its distance and backed away from an actor who walks up). v12's windows
    continue the clip so far, so a window that walked in as v3's did would add up (one walks
    in about 0.2 m): beside the actor standing still for 4 s the reactor walks in over the first
    second, then holds its distance. v3 stays loadable by path."""
    actor, _ = handshake_actor(fps=30.0, seconds=6.0)
    v3 = load_checkpoint(STARTER_V3)
    assert not v3.config.data.time_reverse and _moves_in(v3, actor[60:84]) > 0.25
    still = np.repeat(actor[72:73], 120, axis=0)
    cfg = dataclasses.replace(starter.config.sampler, method="dpmpp2m", steps=5)
    assert cfg.long_clips == "continue"
    out = ReactionSampler(starter, cfg, device="cpu").run(still, variations=2, seed=0).run_to_end()
    root = starter.skeleton.index(starter.skeleton.root)
    gap = np.linalg.norm((out[:, :, root] - still[None, :, root])[..., [0, 2]], axis=-1)
    assert np.ptp(gap[:, 30:], axis=1).max() < 0.2, gap[:, ::15]
    assert gap[:, 30:].min() > 0.6                                 # beside the actor, not on it


def test_the_second_starter_stays_loadable_by_path():
    v2 = load_checkpoint(STARTER_V2)
    assert v2.config.data.origin == "first_frame_ground" and not v2.config.model.root_relative
    actor, skel = handshake_actor(fps=30.0, seconds=1.0)
    cfg = dataclasses.replace(v2.config.sampler, steps=5)
    out = ReactionSampler(v2, cfg, device="cpu").run(actor, seed=0).run_to_end()
    assert out.shape == (1, 30, skel.num_joints, 3) and np.isfinite(out).all()


def test_the_first_starter_stays_loadable_by_path():
    v1 = load_checkpoint(STARTER_V1)
    assert v1.config.data.origin == "per_frame" and not len(v1.null_actor)
    actor, skel = handshake_actor(fps=30.0, seconds=1.0)
    cfg = dataclasses.replace(v1.config.sampler, steps=5)
    out = ReactionSampler(v1, cfg, device="cpu").run(actor, seed=0).run_to_end()
    assert out.shape == (1, 30, skel.num_joints, 3) and np.isfinite(out).all()


@pytest.mark.slow
def test_starter_reacts_to_a_five_second_actor_it_never_saw(starter):
    actor, skel = handshake_actor(fps=30.0, seconds=5.0)
    out = ReactionSampler(starter, device="cpu").run(actor, seed=3).run_to_end()
    assert out.shape == (1, 150, skel.num_joints, 3)
    plausible(out[0], actor, skel)
    on_the_floor(out[0], actor, skel)


@pytest.mark.slow
def test_starter_reacts_to_the_held_out_cmu_clip(starter, cmu_pair_dir):
    skel = starter.skeleton
    actor = resample(joint_positions_for(skel, read_bvh(cmu_pair_dir / "a.bvh"), CMU_UNIT_M)[1:], 120, 30)
    held_out = actor[int(0.65 * len(actor)):]                  # cmu_starter's holdout range
    out = ReactionSampler(starter, device="cpu").run(held_out, seed=0).run_to_end()
    assert out.shape[1] == len(held_out)
    plausible(out[0], held_out, skel)
    on_the_floor(out[0], held_out, skel)
