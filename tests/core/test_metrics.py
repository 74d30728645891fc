"""Evaluation metrics on hand-made inputs with known values."""
import numpy as np
import pytest

from model_core.research import metrics as M


def _rng(seed=0):
    return np.random.default_rng(seed)


def test_mpjpe_of_a_constant_10mm_offset_is_10():
    gt = _rng().normal(size=(4, 20, 7, 3))
    offset = np.array([0.006, 0.0, 0.008])  # |offset| = 10 mm
    assert M.mpjpe(gt + offset, gt) == pytest.approx(10.0)
    assert M.mpjpe(gt, gt) == 0.0


def test_mpjpe_broadcasts_a_samples_axis():
    gt = _rng().normal(size=(3, 10, 5, 3))
    pred = np.stack([gt + [0.01, 0, 0], gt + [0.03, 0, 0]], axis=1)  # (W, K, N, J, 3)
    assert M.mpjpe(pred, gt[:, None]) == pytest.approx(20.0)


def test_mpjve_of_a_linear_drift_is_its_per_frame_speed_and_ignores_offsets():
    gt = _rng().normal(size=(30, 5, 3))
    n = np.arange(30)[:, None, None]
    drift = gt + n * np.array([0.0, 0.003, 0.004])  # 5 mm per frame
    assert M.mpjve(drift, gt) == pytest.approx(5.0)
    assert M.mpjve(gt + 0.5, gt) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="2 frames"):
        M.mpjve(gt[:1], gt[:1])


def test_shape_errors_say_what_is_wrong():
    with pytest.raises(ValueError, match="broadcast"):
        M.mpjpe(np.zeros((10, 5, 3)), np.zeros((10, 4, 3)))
    with pytest.raises(ValueError, match="frames, joints, 3"):
        M.mpjpe(np.zeros((10, 5)), np.zeros((10, 5)))


def _feet(step_xz=(0.0, 0.0), frames=20, height=0.0):
    n = np.arange(frames)[:, None]
    foot = np.zeros((frames, 1, 3))
    foot[:, 0, 0] = n[:, 0] * step_xz[0]
    foot[:, 0, 2] = n[:, 0] * step_xz[1]
    foot[:, 0, 1] = height
    return foot


def test_foot_sliding_planted_foot_is_zero_and_sliding_foot_scores_its_speed():
    kw = dict(height_threshold=0.05, speed_threshold=0.01)
    planted = M.foot_sliding(_feet(), **kw)
    assert planted.value == 0.0 and planted.contact_fraction == 1.0
    sliding = M.foot_sliding(_feet((0.003, 0.004)), **kw)  # 5 mm/frame along the floor
    assert sliding.value == pytest.approx(5.0) and sliding.contact_fraction == 1.0


def test_foot_sliding_contact_rule_excludes_fast_and_lifted_feet():
    kw = dict(height_threshold=0.05, speed_threshold=0.01)
    fast = M.foot_sliding(_feet((0.02, 0.0)), **kw)  # 20 mm/frame: a step, not contact
    assert np.isnan(fast.value) and fast.contact_fraction == 0.0
    # Two feet: one planted on the floor, one sliding 8 mm/frame at 30 cm above its lowest point
    # for half the window -> only planted and low frames count.
    f = np.concatenate([_feet(), _feet((0.008, 0.0))], axis=1)
    f[:10, 1, 1] = 0.3
    out = M.foot_sliding(f, **kw)
    # contact steps: foot 0 all 19 (speed 0); foot 1 steps 10..18 (9 steps, 8 mm)
    assert out.value == pytest.approx(9 * 8.0 / (19 + 9))
    assert out.contact_fraction == pytest.approx((19 + 9) / 38)


def test_bone_length_error_and_std():
    bones = np.array([[1, 0], [2, 1]])
    gt = np.zeros((10, 3, 3))
    gt[:, 1, 1] = 0.5
    gt[:, 2, 1] = 0.8            # bones 0.5 and 0.3 m
    pred = gt.copy()
    pred[:, 2, 1] = 0.82         # second bone 20 mm too long
    assert M.bone_length_error(pred, gt, bones) == pytest.approx(10.0)  # mean of 0 and 20
    assert M.bone_length_std(gt, bones) == pytest.approx(0.0, abs=1e-9)
    wobble = gt.copy()
    wobble[::2, 2, 1] = 0.81     # second bone alternates 0.31 / 0.30: std 5 mm
    assert M.bone_length_std(wobble, bones) == pytest.approx(2.5)


def test_hand_contact_distance_only_counts_gt_contact_frames():
    frames = 6
    actor = np.zeros((frames, 2, 3))
    actor[:, 1, 0] = 1.0                       # second actor hand joint far away
    gt = np.zeros((frames, 2, 3))
    gt[:, :, 2] = 0.5                          # GT reactor hands 0.5 m away ...
    gt[:3, 0, 2] = 0.05                        # ... except frames 0-2, 5 cm: contact
    pred = gt.copy()
    pred[:, 0, 2] = 0.2                        # prediction stays 20 cm away
    out = M.hand_contact_distance(pred, gt, actor, threshold=0.1)
    assert out.frames == 3 and out.value == pytest.approx(200.0)
    exact = M.hand_contact_distance(gt, gt, actor, threshold=0.1)
    assert exact.value == pytest.approx(50.0)
    none = M.hand_contact_distance(pred, gt, actor, threshold=0.01)
    assert none.frames == 0 and np.isnan(none.value)


def test_diversity_of_identical_features_is_zero_and_known_for_two_points():
    rng = _rng()
    assert M.diversity(np.ones((50, 8)), pairs=10, rng=rng).value == 0.0
    # Two clusters 3 apart, each pair is same-cluster (0) or cross-cluster (3).
    two = np.array([[0.0, 0.0]] * 2 + [[3.0, 0.0]] * 2)
    d = M.diversity(two, pairs=300, rng=rng, repeats=200)
    assert d.pairs == 2 and d.repeats == 200
    # P(a drawn pair is cross-cluster) = 2/3 for a random split of 4 into ordered halves
    assert d.value == pytest.approx(2.0, abs=0.25)
    with pytest.raises(ValueError, match="M >= 2"):
        M.diversity(np.ones((1, 3)), pairs=3, rng=rng)


def test_multimodality_per_window_pairwise_mean_with_interval():
    f = np.zeros((4, 3, 2))
    f[:, 1, 0] = 1.0
    f[:, 2, 1] = 1.0          # pairwise distances 1, 1, sqrt 2 in every window
    out = M.multimodality(f)
    assert out.mean == pytest.approx((2 + np.sqrt(2)) / 3) and out.half_width == pytest.approx(0.0)
    assert out.groups == 4
    f[0] *= 2.0               # one window twice as spread
    out = M.multimodality(f)
    per = np.array([2, 1, 1, 1]) * (2 + np.sqrt(2)) / 3
    assert out.mean == pytest.approx(per.mean())
    assert out.half_width == pytest.approx(3.182 * per.std(ddof=1) / 2)  # t(3 dof) * s / sqrt(4)
    with pytest.raises(ValueError, match="K >= 2"):
        M.multimodality(np.zeros((3, 1, 2)))


def test_fid_identical_is_zero_and_shift_gives_squared_mean_distance():
    x = _rng(1).normal(size=(500, 6)) @ _rng(2).normal(size=(6, 6))
    same = M.frechet_distance(x, x)
    assert same.value == pytest.approx(0.0, abs=1e-6) and not same.regularized
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 3.0])
    moved = M.frechet_distance(x, x + shift)
    assert moved.value == pytest.approx((shift ** 2).sum(), rel=1e-6)


def test_fid_matches_closed_form_for_diagonal_gaussians():
    # Gaussians with diagonal covariances: FID = |dmu|^2 + sum (s_a - s_b)^2 (s = std).
    rng = _rng(3)
    z = rng.normal(size=(20000, 3))
    z = (z - z.mean(0)) / z.std(0, ddof=1)
    a = z * [1.0, 2.0, 0.5]
    b = z[::-1] * [2.0, 2.0, 1.5] + [1.0, 0.0, 0.0]
    expected = 1.0 + (1 - 2) ** 2 + 0 + (0.5 - 1.5) ** 2
    assert M.frechet_distance(a, b).value == pytest.approx(expected, rel=1e-3)


def test_fid_with_few_samples_is_regularized_and_says_so():
    x = _rng(4).normal(size=(5, 16))
    out = M.frechet_distance(x, x + 1.0)
    assert out.regularized and "Ledoit-Wolf shrinkage" in out.note
    assert out.value == pytest.approx(16.0, rel=1e-6)   # same covariance, mean shift of 1 per dim
    assert np.isfinite(M.frechet_distance(x, _rng(5).normal(size=(7, 16))).value)
    with pytest.raises(ValueError, match="at least 2"):
        M.frechet_distance(x[:1], x)


def test_psd_sqrt_squares_back():
    a = _rng(6).normal(size=(5, 5))
    s = a @ a.T
    r = M.psd_sqrt(s)
    assert np.allclose(r @ r, s, atol=1e-9)


def test_root_step_spike_flags_a_seam_and_not_smooth_fast_travel():
    from model_core.research.metrics import motion_quality
    n = 60
    t = np.arange(n)[:, None, None]
    fast = np.zeros((n, 2, 3)); fast[..., 0] = 0.08 * t[..., 0]          # 2.4 m/s at 30 fps, smooth
    seam = np.zeros((n, 2, 3)); seam[..., 0] = 0.01 * t[..., 0]
    seam[30:, :, 0] += 0.3                                                # one 0.3 m jump
    args = dict(root=0, feet=np.array([1]), bones=np.array([[1, 0]]), floor=np.array([0.0]))
    assert motion_quality(fast, **args).root_step_spike < 1.0
    assert motion_quality(seam, **args).root_step_spike == pytest.approx(300.0, abs=1.0)
    assert motion_quality(fast, **args).root_step_max == pytest.approx(80.0)


def test_stance_leg_stretch_reads_the_lower_foots_leg():
    """Two legs (hip, knee, ankle) of 0.4 m bones: the straight one stands lower, the bent one
    (knee at 90 degrees) is lifted; then the bent one stands lower."""
    s = np.sqrt(0.08)                                   # 0.4 m bones at 90 degrees: ankle 0.566 m below
    straight = [[0, 1.0, 0], [0, 0.6, 0], [0, 0.2, 0]]
    bent = [[0.3, 1.0, 0], [0.3 + s, 1.0 - s, 0], [0.3, 1.0 - 2 * s, 0]]
    x = np.array([straight + bent] * 4)                 # (4, 6, 3)
    legs = [(0, 1, 2), (3, 4, 5)]
    assert M.stance_leg_stretch(x, legs) == pytest.approx(1.0)
    x[:, 3:, 1] -= 0.5                                  # the bent leg's ankle now the lower one
    assert M.stance_leg_stretch(x, legs) == pytest.approx(np.sqrt(2) / 2)
    assert M.stance_leg_stretch(np.stack([x, x]), legs) == pytest.approx(np.sqrt(2) / 2)  # leading axes
