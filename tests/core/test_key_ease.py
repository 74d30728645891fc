"""A key far from the model's pose is reached at a person's pace: `rig.solve.ease_to_targets` with
`max_step` lengthens the raised-cosine ease of a joint whose residual it would carry faster."""
import numpy as np
import torch

from model_core.rig.solve import ease_to_targets


def _one_key(residual: float, frames: int = 80):
    x = np.zeros((1, frames, 3, 3))
    mask = np.zeros((frames, 3), bool)
    mask[40, 1] = True
    targets = np.zeros((frames, 3, 3))
    targets[40, 1] = [residual, 0.0, 0.0]
    return x, mask, targets


def test_a_large_residual_eases_at_most_max_step_per_frame():
    x, mask, targets = _one_key(0.6)
    plain = ease_to_targets(x, mask, targets, 8)
    paced = ease_to_targets(x, mask, targets, 8, max_step=0.05, longest=32)
    step = lambda y: np.abs(np.diff(y[0, :, 1, 0])).max()
    assert step(plain) > 0.09                        # over 8 frames: 0.6 m at up to 105 mm/frame
    assert step(paced) <= 0.05 + 1e-9                # ... eased over more frames: within the pace
    assert paced[0, 40, 1, 0] == 0.6                 # the key is met exactly
    np.testing.assert_array_equal(paced[0, :, [0, 2]], 0.0)   # the other joints are untouched


def test_a_small_residual_keeps_the_falloff_and_the_pace_has_a_longest():
    x, mask, targets = _one_key(0.05)
    np.testing.assert_array_equal(ease_to_targets(x, mask, targets, 8, max_step=0.05, longest=32),
                                  ease_to_targets(x, mask, targets, 8))
    x, mask, targets = _one_key(3.0)
    capped = ease_to_targets(x, mask, targets, 8, max_step=0.05, longest=16)
    assert np.count_nonzero(capped[0, :, 1, 0]) == 2 * 16 + 1   # 16 frames each side, no more


def test_numpy_and_torch_ease_alike():
    x, mask, targets = _one_key(0.6)
    x = x + np.random.default_rng(0).normal(0, 0.01, x.shape)
    a = ease_to_targets(x, mask, targets, 8, max_step=0.05, longest=32)
    b = ease_to_targets(torch.as_tensor(x), mask, targets, 8, max_step=0.05, longest=32)
    np.testing.assert_allclose(a, b.numpy(), atol=1e-12)
