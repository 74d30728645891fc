"""model_core.pipeline on the real CMU take: whole-clip coverage at any fps, same fps and frame count
out, the cleanup hook, fitting to a rig, cancelling and implausible heights refused."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from model_core.checkpoint import load_checkpoint
from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
from model_core.motion.resample import sample_at
from model_core.pipeline import HeightError, PipelineConfig, PipelineError, ReactionPipeline, ReactionRequest
from model_core.sampler import Constraints

STARTER = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints" / "remos_cmu_starter.pt"


@pytest.fixture(scope="module")
def pipe():
    model = load_checkpoint(STARTER)
    return ReactionPipeline(model, dataclasses.replace(model.config.sampler, steps=2),
                            PipelineConfig(seed=3, device="cpu"))


@pytest.fixture(scope="module")
def actor120(cmu_pair_dir, pipe):
    """The real actor (frame 0, the calibration pose, dropped) at its own 120 fps."""
    return joint_positions_for(pipe.skeleton, read_bvh(cmu_pair_dir / "a.bvh"), CMU_UNIT_M)[1:]


def _at(actor120: np.ndarray, fps: float, frames: int) -> np.ndarray:
    return sample_at(actor120, np.arange(frames) * (120.0 / fps))


@pytest.mark.parametrize("fps", [24.0, 25.0, 60.0, 120.0])
def test_model_frames_cover_the_whole_clip(pipe, actor120, fps):
    actor = _at(actor120, fps, 100 if fps < 100 else 300)
    model = pipe.resample_in(actor, fps)
    assert (len(model) - 1) / pipe.fps >= (len(actor) - 1) / fps       # the last model frame reaches the end
    np.testing.assert_allclose(model[-1], actor[-1])                    # ... and sees the last actor pose
    np.testing.assert_allclose(model[0], actor[0])


@pytest.mark.parametrize("fps", [24.0, 60.0])
def test_every_frame_of_the_result_moves(pipe, actor120, fps):
    """A 100-frame actor at 24 fps (and 60 fps, where the old whole-model-frames resampling held the
    last two frames on one model frame): same frame count out, and no frame repeats the one before."""
    actor = _at(actor120, fps, 100)
    # 10 steps, not the fixture's 2: the starter's 2-step samples slow down towards the clip's
    # end (tail/median speed 0.19 at 2 steps, 0.32 at 10, 2.3 at 50), which is not what this tests
    pipe = ReactionPipeline(pipe.model, dataclasses.replace(pipe.model.config.sampler, steps=10),
                            PipelineConfig(seed=3, device="cpu"))
    out = pipe(ReactionRequest(actor, fps))
    assert out.shape == (1, 100, pipe.skeleton.num_joints, 3) and np.isfinite(out).all()
    step = np.linalg.norm(np.diff(out[0], axis=0), axis=-1).max(axis=-1)   # per frame, the joint moving most
    assert step.min() > 1e-4, f"frame {int(step.argmin()) + 1} holds the pose of the frame before"
    # the reactor's speed at the end is of the same order as over the clip (not a frozen tail)
    assert step[-5:].mean() > 0.2 * np.median(step)


def test_cleanup_stages_run_before_the_fit_and_targets_stay_exact(pipe, actor120):
    actor = _at(actor120, 30.0, 40)
    J = pipe.skeleton.num_joints
    mask = np.zeros((40, J), dtype=bool)
    hand = pipe.skeleton.index("RightHand")
    mask[:, hand] = True
    targets = Constraints(mask, actor.copy())   # the right hand follows the actor's right hand
    rest = actor[0] * 1.1                        # a rig 10 % larger than the actor
    seen = []

    def lift(joints, request, skeleton):
        seen.append((joints.shape, request.fps, skeleton.name))
        return joints + np.array([0.0, 0.05, 0.0])

    pipe.cleanup_stages.append(lift)
    try:
        out = pipe(ReactionRequest(actor, 30.0, targets, rest))[0]
    finally:
        pipe.cleanup_stages.remove(lift)
    assert seen == [((1, 40, J, 3), 30.0, "cmu")]
    np.testing.assert_allclose(out[:, hand], actor[:, hand], atol=1e-4)            # pins met after the cleanup
    parents = np.asarray(pipe.skeleton.parents)
    lengths = np.linalg.norm(out[:, 1:] - out[:, parents[1:]], axis=-1)
    want = np.linalg.norm(rest[1:] - rest[parents[1:]], axis=-1)
    free = [j - 1 for j in range(1, J) if j not in (hand, parents[hand], parents[parents[hand]])]
    np.testing.assert_allclose(lengths[:, free], np.broadcast_to(want[free], lengths[:, free].shape), atol=1e-6)


def test_cancel_leaves_no_result(pipe, actor120):
    run = pipe.run(ReactionRequest(_at(actor120, 30.0, 40), 30.0))
    next(run)
    run.close()
    assert run.result is None
    with pytest.raises(StopIteration):
        next(run)


def test_implausible_heights_and_bad_inputs_are_refused(pipe, actor120):
    actor = _at(actor120, 30.0, 20)
    with pytest.raises(HeightError, match=r"actor is 128 m tall.*units"):
        pipe.run(ReactionRequest(actor * 100.0, 30.0))           # centimetres read as metres
    with pytest.raises(HeightError, match="target rig is 0.0128 m tall"):
        pipe.run(ReactionRequest(actor, 30.0, rest=actor[0] * 0.01))
    loose = ReactionPipeline(pipe.model, pipe.sampler.config, PipelineConfig(check_height=False, device="cpu"))
    loose.run(ReactionRequest(actor * 100.0, 30.0)).close()       # the check can be turned off
    with pytest.raises(PipelineError, match="must have shape"):
        pipe.run(ReactionRequest(actor[:, :5], 30.0))
    with pytest.raises(PipelineError, match="fps must be a positive"):
        pipe.run(ReactionRequest(actor, 0.0))
    with pytest.raises(PipelineError, match="constraints cover 3 frames"):
        pipe.run(ReactionRequest(actor, 30.0, Constraints(np.ones((3, actor.shape[1]), bool), actor[:3])))
