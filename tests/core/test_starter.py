"""The shipped starter checkpoint loads and samples plausible reactions."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from model_core.checkpoint import load_checkpoint
from model_core.choreography import handshake_actor
from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
from model_core.motion.resample import resample
from model_core.repairs import attached_repairs
from model_core.sampler import ReactionSampler
from model_core.research.train import load_recipe

CHECKPOINTS = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints"
STARTER = CHECKPOINTS / "remos_cmu_starter.pt"


@pytest.fixture(scope="module")
def starter():
    return load_checkpoint(STARTER)


def plausible(reactor: np.ndarray, actor: np.ndarray, skeleton) -> None:
    assert np.isfinite(reactor).all()
    bones = [(j, p) for j, p in enumerate(skeleton.parents) if p >= 0]
    lengths = np.array([[np.linalg.norm(f[j] - f[p]) for j, p in bones] for f in reactor])
    # bones keep their length (m) in the raw output, roughly; the pipeline's cleanup restores them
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
    # a single-person motion prior, a "no actor" input, floor-relative windows, the body fed to
    # the network relative to its root, a strong acceleration loss, half the pair windows
    # played backwards, 2 heads of 32, the feet in window space as per-frame steps, a 400x bone
    # loss, and known frames clean in half of the body windows (so that windows sampled one
    # after another continue the clip)
    assert starter.config.data.origin == "first_frame_ground" and set(starter.null_actor) == {"body", "hand"}
    assert starter.checkpoint_extra["train"]["solo_train_windows"] > 10000
    assert starter.config.model.root_relative and starter.config.loss.acceleration == 20.0
    assert starter.config.data.time_reverse == 0.5 and starter.config.model.heads == 2
    m = starter.config.model
    assert m.window_feet and m.foot_velocity and m.known_frames == 0.5 and starter.config.loss.bone == 400.0
    sampler = starter.config.sampler
    assert sampler.long_clips == "continue" and sampler.continue_context == 8
    assert sampler.relocation_speed == 0.45 and (sampler.reaction_strength, sampler.hand_reaction_strength) == (0.5, 1)


def _lineage(train_record: dict) -> list[dict]:
    """The training records of a checkpoint's runs, first run first."""
    chain = [train_record]
    while "fine_tuned_from" in chain[-1]:
        chain.append(chain[-1]["fine_tuned_from"]["train"])
    return chain[::-1]


def test_the_recipe_is_the_starters_config_and_its_runs_are_the_recorded_ones(starter):
    """configs/cmu_starter_recipe.toml: its last run's config is the one stored with the starter
    (but where the runs wrote), and its runs are the ten recorded in the starter's lineage, with
    their stages, step counts and data."""
    runs = load_recipe("cmu_starter_recipe")
    unset = {"out_dir": "", "init_from": ""}
    stored = dataclasses.replace(starter.config, train=dataclasses.replace(starter.config.train, **unset))
    last = runs[-1].config
    assert dataclasses.replace(last, train=dataclasses.replace(last.train, **unset)) == stored
    records = _lineage(starter.checkpoint_extra["train"])
    assert len(records) == len(runs) == 10
    for run, record in zip(runs, records):
        train_cfg = run.config.train
        assert record["pretrain_steps"] == train_cfg.pretrain_steps, run.name
        for stage in train_cfg.stages:
            assert record["stages"][stage]["steps"] == train_cfg.pretrain_steps + train_cfg.steps, (run.name, stage)
        data = dataclasses.asdict(run.config.data)
        assert {k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items() if k in record["data"]} == \
            record["data"], run.name
    assert [bool("fine_tuned_from" in r) for r in records] == [False] + [True] * 9


def test_one_starter_ships():
    assert sorted(p.name for p in CHECKPOINTS.glob("*.pt")) == ["remos_cmu_starter.pt"]


def test_the_starter_walks_in_once_on_an_actor_who_stands(starter):
    """The one pair take only approaches; a model that learned "always walk in" walks in about
    0.2 m in every window, and windows that continue the clip add that up. Beside the demo actor
    standing still for 4 s with its hand out, the reactor walks in over the first second, then
    holds its distance."""
    actor, _ = handshake_actor(fps=30.0, seconds=6.0)
    still = np.repeat(actor[72:73], 120, axis=0)
    cfg = dataclasses.replace(starter.config.sampler, method="dpmpp2m", steps=5)
    assert cfg.long_clips == "continue"
    out = ReactionSampler(starter, cfg, device="cpu").run(still, variations=2, seed=0).run_to_end()
    root = starter.skeleton.index(starter.skeleton.root)
    gap = np.linalg.norm((out[:, :, root] - still[None, :, root])[..., [0, 2]], axis=-1)
    assert np.ptp(gap[:, 30:], axis=1).max() < 0.2, gap[:, ::15]
    assert gap[:, 30:].min() > 0.6                                 # beside the actor, not on it


@pytest.mark.slow
def test_starter_reacts_to_a_five_second_actor_it_never_saw(starter):
    actor, skel = handshake_actor(fps=30.0, seconds=5.0)
    cfg = starter.config
    sampler = ReactionSampler(starter, device="cpu", repairs=attached_repairs(cfg.sampler, cfg.cleanup))
    out = sampler.run(actor, seed=3).run_to_end()
    assert out.shape == (1, 150, skel.num_joints, 3)
    plausible(out[0], actor, skel)
    on_the_floor(out[0], actor, skel)


@pytest.mark.slow
def test_starter_reacts_to_the_held_out_cmu_clip(starter, cmu_pair_dir):
    skel = starter.skeleton
    actor = resample(joint_positions_for(skel, read_bvh(cmu_pair_dir / "a.bvh"), CMU_UNIT_M)[1:], 120, 30)
    held_out = actor[int(0.65 * len(actor)):]                  # cmu_starter's holdout range
    out = ReactionSampler(starter, device="cpu", repairs=attached_repairs(starter.config.sampler, starter.config.cleanup)).run(held_out, seed=0).run_to_end()
    assert out.shape[1] == len(held_out)
    plausible(out[0], held_out, skel)
    on_the_floor(out[0], held_out, skel)
