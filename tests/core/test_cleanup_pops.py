"""The cleanup cannot pop: beside real held-out actors (a run, a walk, a dance; seeds 0 and 1; the
add-on's defaults), no stage of `clean_reaction` gives a joint a one-frame step larger than the
raw sample's largest one-frame step of that joint. A planned step swings the foot faster than a
model's gliding foot moved, so the leg's joints below the hip may move as fast as the gait's
planned foot does, and no faster (a knee flipping about its planted foot does not). Failed before
the knee of a planned step bent toward the pelvis's front (the brisk walk's knee: 359 mm/frame
against its raw 230), before a bone the model shrinks got its length back along its low-passed
direction (the running shoulder 102 against 76) and before a swing ending out of reach eased the
leg's last straightening (the walking knee 132 against its planned foot's 124)."""
import dataclasses

import numpy as np
import pytest
import torch

from model_core.repairs.cleanup import STAGES
from model_core.repairs.feet import leg_chains
from model_core.research import interaction_quality as iq

pytestmark = pytest.mark.slow

TOLERANCE = 0.002   # m/frame: CPU noise and a low-pass's ripple


@pytest.fixture(scope="module")
def model(starter_model):
    return starter_model


def _traced(model, clip, seed: int) -> tuple[np.ndarray, dict]:
    """The raw sample (F, J, 3) and the cleanup's per-stage trace beside `clip` at the add-on's defaults."""
    from model_core.pipeline import ReactionRequest
    from model_core.settings import GenerationSettings, make_pipeline

    pipe = make_pipeline(model, dataclasses.replace(GenerationSettings(), seed=seed))
    request = ReactionRequest(np.asarray(clip.actor, np.float64), float(clip.fps))
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = pipe.run(request)
        run.run_to_end()
    finally:
        torch.set_num_threads(before)
    raw = pipe.resample_out(run.sampling.result, request.frames, request.fps)
    trace: dict = {}
    stage = pipe.cleanup_stages[0]   # the contact cleanup (`clean_reaction`); the hands are met again after it
    stage(raw, request, model.skeleton, trace=trace)
    return raw[0], {k: v[0] for k, v in trace.items()}


def _largest_steps(x: np.ndarray) -> np.ndarray:
    """(J,) each joint's largest one-frame step (m/frame)."""
    return np.linalg.norm(np.diff(x, axis=0), axis=-1).max(axis=0)


@pytest.mark.parametrize("label, key", [("run", "2_3"), ("walk", "2_2"), ("dance", "5_11")])
def test_no_cleanup_stage_makes_a_joint_step_faster_than_the_raw_sample(model, cmu_single_dir, label, key):
    skel = model.skeleton
    (clip,) = iq.held_out_clips(skel, float(model.fps), seconds=6.0, solo_root=cmu_single_dir,
                                trials=((label, key),), still_from=None, with_variants=False, demo=False,
                                take=cmu_single_dir / "no pair here")
    failures = []
    for seed in (0, 1):
        raw, trace = _traced(model, clip, seed)
        assert list(trace) == list(STAGES)
        limit = _largest_steps(raw)
        planned = _largest_steps(trace["gait"])
        for _hip, knee, ankle, below in leg_chains(skel):
            leg = [knee, ankle] + list(below)
            limit[leg] = np.maximum(limit[leg], planned[[ankle] + list(below)].max())
        for name in STAGES:
            if name == "gait":   # the plan's targets, not a motion: its feet bound the legs above
                continue
            over = _largest_steps(trace[name]) - limit
            j = int(np.argmax(over))
            if over[j] > TOLERANCE:
                failures.append(f"seed {seed} {name}: {skel.joint_names[j]} "
                                f"{1000 * (limit[j] + over[j]):.0f} > {1000 * limit[j]:.0f} mm/frame")
    assert not failures, failures
