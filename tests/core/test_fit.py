"""Fitting generated joints to a rig's segment lengths, pins and keys (pure numpy, no Blender)."""
from __future__ import annotations

import numpy as np
import pytest

from model_core.rig.fit import fit_to_rig
from model_core.skeleton import preset

CMU = preset("cmu")
PARENTS = np.array(CMU.parents)


def _rest(rng, scale: float = 0.15) -> np.ndarray:
    rest = np.zeros((CMU.num_joints, 3))
    for j in range(1, CMU.num_joints):
        rest[j] = rest[PARENTS[j]] + rng.normal(size=3) * scale
    return rest


def _lengths(points: np.ndarray) -> np.ndarray:
    """(..., J-1) segment lengths child - parent."""
    return np.linalg.norm(points[..., 1:, :] - points[..., PARENTS[1:], :], axis=-1)


def _random_pose(rng, lengths, frames):
    """Poses with the given segment lengths (lengths (J,), 0 for the root), random directions."""
    out = np.zeros((frames, CMU.num_joints, 3))
    out[:, 0] = rng.normal(size=(frames, 3))
    for j in range(1, CMU.num_joints):
        d = rng.normal(size=(frames, 3))
        out[:, j] = out[:, PARENTS[j]] + lengths[j] * d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def _cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-300)


@pytest.mark.parametrize("pinned", [["RightHand"], ["RightHand", "LeftHand"],
                                    ["RightHand", "LeftHand", "LeftFoot", "Head"], ["Hips", "RightHand"]])
def test_fit_keeps_rig_lengths_and_meets_pins(pinned):
    rng = np.random.default_rng(3)
    rest = _rest(rng)
    lengths = np.concatenate([[0.0], _lengths(rest)])
    generated = rest[None] + rng.normal(size=(40, CMU.num_joints, 3)) * 0.3  # wrong proportions
    targets = _random_pose(rng, lengths, 40)   # poses the rig can take, far apart
    mask = np.zeros((40, CMU.num_joints), dtype=bool)
    mask[:, [CMU.index(n) for n in pinned]] = True
    mask[::7] = False                          # some frames unconstrained: a second pattern
    out = fit_to_rig(generated, rest, CMU, (mask, targets))
    assert out.shape == generated.shape and out.dtype == np.float64
    assert np.abs(_lengths(out) - lengths[1:]).max() < 1e-3    # the rig's own segment lengths
    assert np.abs(out[mask] - targets[mask]).max() < 1e-6       # pins exactly on target
    # frames without constraints come out as the unconstrained fit
    plain = fit_to_rig(generated, rest, CMU)
    np.testing.assert_allclose(out[::7], plain[::7], atol=1e-12)


def test_unconstrained_fit_keeps_directions_and_exact_lengths():
    rng = np.random.default_rng(5)
    rest = _rest(rng)
    generated = rest[None] * 1.7 + rng.normal(size=(30, CMU.num_joints, 3)) * 0.2
    out = fit_to_rig(generated, rest, CMU)
    np.testing.assert_allclose(_lengths(out), np.broadcast_to(_lengths(rest), (30, CMU.num_joints - 1)),
                               atol=1e-12)
    d_gen = generated[:, 1:] - generated[:, PARENTS[1:]]
    d_fit = out[:, 1:] - out[:, PARENTS[1:]]
    # the hip and shoulder girdles take the rig's own rest shape and the knees bend so the ankles
    # keep their floor-plane paths (tests/core/test_retarget_feet.py); every other segment keeps
    # its generated direction
    own = CMU.indices(["LHipJoint", "LeftUpLeg", "RHipJoint", "RightUpLeg", "LeftShoulder", "LeftArm",
                       "RightShoulder", "RightArm", "LeftLeg", "LeftFoot", "RightLeg", "RightFoot"])
    kept = np.setdiff1d(np.arange(1, CMU.num_joints), own) - 1
    assert (_cos(d_gen, d_fit)[:, kept] > 1 - 1e-12).all()
    # a zero-length generated segment takes the rig's rest direction
    generated[:, CMU.index("LeftForeArm")] = generated[:, CMU.index("LeftArm")]
    out = fit_to_rig(generated, rest, CMU)
    j = CMU.index("LeftForeArm")
    seg = out[:, j] - out[:, PARENTS[j]]
    assert (_cos(seg, rest[j] - rest[PARENTS[j]]) > 1 - 1e-12).all()


def test_target_out_of_reach_moves_the_root():
    rng = np.random.default_rng(7)
    rest = _rest(rng, scale=0.1)
    lengths = np.concatenate([[0.0], _lengths(rest)])
    generated = np.repeat(rest[None], 10, axis=0)
    hand = CMU.index("RightHand")
    chain, j = [], hand
    while j > 0:
        chain.append(j)
        j = PARENTS[j]
    reach = lengths[chain].sum()               # root -> wrist, fully stretched
    plain = fit_to_rig(generated, rest, CMU)
    mask = np.zeros((10, CMU.num_joints), dtype=bool)
    mask[:, hand] = True
    targets = np.zeros_like(generated)
    away = np.array([1.0, 0.3, -0.5]) / np.linalg.norm([1.0, 0.3, -0.5])
    targets[:, hand] = plain[:, 0] + (reach + 0.5 + 0.05 * np.arange(10))[:, None] * away
    out = fit_to_rig(generated, rest, CMU, (mask, targets))
    assert np.abs(out[:, hand] - targets[:, hand]).max() < 1e-6   # on target exactly
    assert np.abs(_lengths(out) - lengths[1:]).max() < 1e-3        # no segment stretched
    moved = out[:, 0] - plain[:, 0]
    assert (np.linalg.norm(moved, axis=-1) > 0.45).all()           # the root walked over
    assert (_cos(moved, np.broadcast_to(away, moved.shape)) > 0.9).all()  # toward the target


def test_the_lowest_foot_keeps_its_height_with_the_rig_legs():
    rng = np.random.default_rng(4)
    rest = _rest(rng, scale=0.1)
    generated = np.repeat(2.0 * rest[None], 5, axis=0)    # a twice-as-large character
    generated[:, :, 1] += 1.0 + 0.1 * np.arange(5)[:, None]
    generated[:, :, [0, 2]] += rng.normal(size=(5, 1, 2))
    out = fit_to_rig(generated, rest, CMU)
    feet = [CMU.index(f) for f in CMU.feet]
    np.testing.assert_allclose(out[:, feet, 1].min(axis=1), generated[:, feet, 1].min(axis=1))  # floor kept
    np.testing.assert_allclose(out[:, 0, [0, 2]], generated[:, 0, [0, 2]])  # ground path kept
    assert np.all(out[:, 0, 1] < generated[:, 0, 1] - 0.05)  # the shorter legs bring the hips down


def test_skeleton_without_legs_in_the_data_keeps_the_root_height():
    somof = preset("somof")
    rest = np.zeros((somof.num_joints, 3))
    gen = np.ones((3, somof.num_joints, 3))   # every leg segment has zero length
    out = fit_to_rig(gen, rest, somof)
    np.testing.assert_allclose(out[:, 0], gen[:, 0])


def test_bad_input_says_what_is_wrong():
    rest = _rest(np.random.default_rng(0))
    good = np.repeat(rest[None], 4, axis=0)
    with pytest.raises(ValueError, match=r"joints must have shape \(frames, 31, 3\)"):
        fit_to_rig(good[:, :30], rest, CMU)
    with pytest.raises(ValueError, match=r"joints must have shape"):
        fit_to_rig(good[0], rest, CMU)
    with pytest.raises(ValueError, match="no frames"):
        fit_to_rig(good[:0], rest, CMU)
    with pytest.raises(ValueError, match=r"rest must have shape \(31, 3\)"):
        fit_to_rig(good, rest[:20], CMU)
    bad = good.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="joints contains NaN"):
        fit_to_rig(bad, rest, CMU)
    mask = np.zeros((4, 31), dtype=bool)
    with pytest.raises(ValueError, match=r"mask must have shape \(4, 31\)"):
        fit_to_rig(good, rest, CMU, (mask[:3], good))
    with pytest.raises(ValueError, match=r"targets must have shape"):
        fit_to_rig(good, rest, CMU, (mask, good[:, :5]))
    with pytest.raises(ValueError, match=r"\(mask, targets\) pair"):
        fit_to_rig(good, rest, CMU, mask)
    targets = good.copy()
    targets[:, 5] = np.nan
    mask[:, 5] = True
    with pytest.raises(ValueError, match="targets contain NaN"):
        fit_to_rig(good, rest, CMU, (mask, targets))
    mask[:, 5] = False   # NaN where nothing is constrained is fine
    np.testing.assert_allclose(fit_to_rig(good, rest, CMU, (mask, targets)), fit_to_rig(good, rest, CMU))


def test_refit_moves_only_the_limb_above_a_missed_pin_and_hits_it():
    from model_core.rig.fit import refit_constrained
    rng = np.random.default_rng(5)
    rest = _rest(rng)
    lengths = np.concatenate([[0.0], _lengths(rest)])
    baked = _random_pose(rng, lengths, 4)
    wrist, elbow = CMU.index("RightHand"), CMU.index("RightForeArm")
    shoulder = CMU.index("RightArm")
    mask = np.zeros((4, CMU.num_joints), dtype=bool)
    mask[:, wrist] = True
    targets = baked.copy()
    # a target the rig missed by 3 cm, toward the shoulder: within the arm's reach
    toward = baked[:, shoulder] - baked[:, wrist]
    targets[:, wrist] = baked[:, wrist] + 0.03 * toward / np.linalg.norm(toward, axis=-1, keepdims=True)
    out = refit_constrained(baked, rest, CMU, (mask, targets))
    np.testing.assert_allclose(out[:, wrist], targets[:, wrist], atol=1e-6)
    np.testing.assert_allclose(_lengths(out), _lengths(baked), atol=1e-3)
    untouched = [j for j in range(CMU.num_joints) if j not in (wrist, elbow)
                 and not np.isin(j, CMU.indices(("RightHandIndex1", "RightHandIndex1End", "RThumbEnd")))]
    np.testing.assert_allclose(out[:, untouched], baked[:, untouched], atol=1e-6)
    assert np.linalg.norm(out[:, shoulder] - baked[:, shoulder]) < 1e-6
