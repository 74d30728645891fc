"""No arm whips faster than the actor moves: the cleanup keeps elbows and wrists within
`cleanup.arm_pace` x the actor's fastest one-frame joint step (`rig.tracks.limb_at_most`).
Beside the CMU pair (seed 1) the network swings an arm from hanging to bent in three frames at
199 mm/frame, against the actor's fastest step of 101: 1.53x before the cap (the issue: <= 1.5x)."""
import numpy as np
import pytest
import torch

from model_core.rig.tracks import limb_at_most


def _swing(frames: int = 40) -> np.ndarray:
    """(frames, 4, 3): a walking shoulder (0), an elbow (1), a wrist (2) with a finger (3); the arm
    swings forward 0.5 m within frames 18-21."""
    t = np.arange(frames)
    x = np.zeros((frames, 4, 3))
    x[:, 0] = np.stack([0.04 * t, np.full(frames, 1.4), np.zeros(frames)], -1)
    u = np.clip((t - 18) / 3.0, 0.0, 1.0)
    x[:, 1] = x[:, 0] + np.stack([0.0 * t, -0.28 + 0.0 * t, 0.1 * u], -1)
    x[:, 2] = x[:, 0] + np.stack([0.0 * t, -0.55 + 0.2 * u, 0.5 * u], -1)
    x[:, 3] = x[:, 2] + [0.0, -0.08, 0.0]
    return x


def test_a_fast_swing_lags_behind_its_path_and_catches_up():
    x = _swing()
    cap = np.full(len(x), 0.1)
    out = limb_at_most(x, 0, [1, 2], cap, carried={2: np.array([3])})
    steps = np.linalg.norm(np.diff(out, axis=0), axis=-1)
    assert np.linalg.norm(np.diff(x[:, 2], axis=0), axis=-1).max() > 0.15   # the swing outruns the cap
    assert steps[:, 1:3].max() <= 0.1 + 1e-9                                 # ... and keeps to it now
    np.testing.assert_allclose(out[:, 0], x[:, 0])                           # the shoulder is untouched
    np.testing.assert_allclose(out[:18], x[:18])                             # before the swing: as it was
    np.testing.assert_allclose(out[-10:], x[-10:], atol=1e-12)               # it has caught up
    np.testing.assert_allclose(out[:, 3] - out[:, 2], x[:, 3] - x[:, 2])     # the finger rides with it


def test_an_arm_slower_than_the_cap_is_unchanged():
    x = _swing()
    np.testing.assert_array_equal(limb_at_most(x, 0, [1, 2], np.full(len(x), 1.0)), x)
    np.testing.assert_array_equal(limb_at_most(x, 0, [1, 2], np.full(len(x), np.inf)), x)


@pytest.mark.slow
def test_beside_the_cmu_pair_no_wrist_outruns_the_actor(starter_model, cmu_pair_dir):
    from model_core.research import interaction_quality as iq
    from model_core.research.quality import cmu_pair

    model = starter_model
    actor, partner = cmu_pair(model.skeleton, float(model.fps), cmu_pair_dir)
    frames = int(round(6.0 * model.fps))
    clip = iq.Clip("CMU pair a.bvh", actor[:frames], float(model.fps), partner=partner[:frames])
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rows = iq.interaction_report(model, [clip], seeds=(1,), file=None)
    finally:
        torch.set_num_threads(before)
    (row,) = [r for r in rows if r.motion == "seed 1"]
    assert row.metrics["wrist_ratio"] <= 1.5, row.metrics
