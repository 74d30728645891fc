"""Evaluation metrics (paper Sec. 5.3 and appendix), numpy only, pure functions.

Units: positions are metres (model space, Y-up); every distance a metric returns is in
millimetres. Velocities are per frame at the data's fps (so MPJVE and foot sliding are
mm/frame, as in the paper). Arrays are (..., N, J, 3): any leading axes (windows, samples)
are averaged over together with frames and joints; predictions broadcast against the GT.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

MM = 1000.0  # metres -> millimetres

# Two-sided 95 % Student-t critical values for 1..30 degrees of freedom (then ~normal):
# with the few windows we evaluate on, 1.96 would understate the interval.
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201,
        2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074,
        2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def _check_pair(pred: np.ndarray, gt: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if pred.ndim < 3 or pred.shape[-1] != 3 or gt.shape[-1] != 3:
        raise ValueError(f"{what}: positions must be (..., frames, joints, 3); got {pred.shape} and {gt.shape}")
    try:
        np.broadcast_shapes(pred.shape, gt.shape)
    except ValueError:
        raise ValueError(f"{what}: prediction {pred.shape} does not broadcast against GT {gt.shape}") from None
    return pred, gt


# ---- pose accuracy ----------------------------------------------------------------------
def mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-joint position error in mm: mean over frames and joints of ||pred - gt||."""
    pred, gt = _check_pair(pred, gt, "MPJPE")
    return float(np.linalg.norm(pred - gt, axis=-1).mean() * MM)


def mpjve(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-frame, per-joint velocity error in mm/frame: mean ||d(pred)/dn - d(gt)/dn||."""
    pred, gt = _check_pair(pred, gt, "MPJVE")
    if pred.shape[-3] < 2 or gt.shape[-3] < 2:
        raise ValueError("MPJVE needs at least 2 frames")
    vp, vg = np.diff(pred, axis=-3), np.diff(gt, axis=-3)
    return float(np.linalg.norm(vp - vg, axis=-1).mean() * MM)


# ---- physical plausibility --------------------------------------------------------------
@dataclass(frozen=True)
class FootSliding:
    """Mean horizontal foot speed on contact frames (mm/frame) and how often feet were in contact."""

    value: float            # nan when no foot is ever in contact
    contact_fraction: float  # contact (frame, foot) entries / all entries


def foot_sliding(feet: np.ndarray, *, height_threshold: float, speed_threshold: float,
                 up_axis: int = 1) -> FootSliding:
    """Foot sliding of foot-joint tracks (..., N, F, 3) in a WORLD frame (metres).

    Contact rule, per foot joint and frame step n -> n+1: the joint is within
    `height_threshold` m of the lowest height that joint reaches in its own motion (the
    windows carry no floor plane, so each motion's lowest foot height is its floor) on both
    frames, AND its 3D speed |p[n+1] - p[n]| is below `speed_threshold` m/frame. The metric
    is the mean horizontal speed |(p[n+1] - p[n]) without the up component| over those
    contact steps, in mm/frame. A planted foot scores 0; a foot sliding slower than the
    speed threshold scores its speed.
    """
    feet = np.asarray(feet, np.float64)
    if feet.ndim < 3 or feet.shape[-1] != 3 or feet.shape[-3] < 2:
        raise ValueError(f"foot sliding needs (..., frames >= 2, feet, 3) positions; got {feet.shape}")
    height = feet[..., up_axis]
    floor = height.min(axis=-2, keepdims=True)
    low = (height - floor) < height_threshold
    low_step = low[..., 1:, :] & low[..., :-1, :]
    step = np.diff(feet, axis=-3)
    slow = np.linalg.norm(step, axis=-1) < speed_threshold
    contact = low_step & slow
    horizontal = np.delete(step, up_axis, axis=-1)
    speed = np.linalg.norm(horizontal, axis=-1)
    n = int(contact.sum())
    value = float(speed[contact].mean() * MM) if n else float("nan")
    return FootSliding(value=value, contact_fraction=n / contact.size)


def bone_lengths(positions: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """Lengths (..., N, B) in metres of (child, parent) index pairs `bones` (B, 2)."""
    positions = np.asarray(positions, np.float64)
    bones = np.asarray(bones, np.int64).reshape(-1, 2)
    if bones.size == 0:
        raise ValueError("no bones given")
    return np.linalg.norm(positions[..., bones[:, 0], :] - positions[..., bones[:, 1], :], axis=-1)


def bone_length_error(pred: np.ndarray, gt: np.ndarray, bones: np.ndarray) -> float:
    """Mean |bone length - GT bone length| in mm over frames and bones."""
    pred, gt = _check_pair(pred, gt, "bone-length error")
    return float(np.abs(bone_lengths(pred, bones) - bone_lengths(gt, bones)).mean() * MM)


def bone_length_std(positions: np.ndarray, bones: np.ndarray) -> float:
    """Std over time of each bone's length, averaged over bones (and motions), in mm."""
    lengths = bone_lengths(positions, bones)
    if lengths.shape[-2] < 2:
        raise ValueError("bone-length std needs at least 2 frames")
    return float(lengths.std(axis=-2).mean() * MM)


# ---- interaction ------------------------------------------------------------------------
def nearest_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per frame, the smallest distance (m) between any joint of a (..., N, A, 3) and of b (..., N, B, 3)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.linalg.norm(a[..., :, None, :] - b[..., None, :, :], axis=-1)
    return d.min(axis=(-1, -2))


@dataclass(frozen=True)
class HandContact:
    """Mean nearest reactor-actor hand distance (mm) on the GT's contact frames."""

    value: float   # nan when the GT has no contact frame
    frames: int    # GT contact frames (over all motions)


def hand_contact_distance(pred_hands: np.ndarray, gt_hands: np.ndarray, actor_hands: np.ndarray,
                          *, threshold: float) -> HandContact:
    """Distance between the reactor's and the actor's nearest hand joints where the GT touches.

    All inputs are (..., N, H, 3) hand-joint positions in one shared frame (metres); pred
    broadcasts against gt/actor (e.g. a leading samples axis). A frame is a GT contact frame
    when the GT reactor's nearest hand joint is within `threshold` m of the actor's; on those
    frames the prediction's nearest hand distance is averaged (mm).
    """
    pred_hands, gt_hands = _check_pair(pred_hands, gt_hands, "hand contact")
    gt_d = nearest_distance(gt_hands, actor_hands)
    pred_d = nearest_distance(pred_hands, actor_hands)
    contact = np.broadcast_to(gt_d < threshold, np.broadcast_shapes(gt_d.shape, pred_d.shape))
    pred_d = np.broadcast_to(pred_d, contact.shape)
    frames = int((gt_d < threshold).sum())
    value = float(pred_d[contact].mean() * MM) if frames else float("nan")
    return HandContact(value=value, frames=frames)


# ---- distribution metrics on learned features -------------------------------------------
@dataclass(frozen=True)
class Diversity:
    """MDM-style Diversity: mean feature distance between two random disjoint subsets."""

    value: float
    pairs: int     # S_d actually used (capped at half the samples)
    repeats: int


def diversity(features: np.ndarray, pairs: int, rng: np.random.Generator, repeats: int = 1) -> Diversity:
    """Mean ||f_i - f_j|| over S_d pairs (i, j) drawn from two random disjoint subsets of the set.

    S_d = min(pairs, M // 2) for M features; the draw is repeated `repeats` times and averaged.
    """
    f = np.asarray(features, np.float64)
    if f.ndim != 2 or f.shape[0] < 2:
        raise ValueError(f"diversity needs (M >= 2, D) features; got {f.shape}")
    s = min(int(pairs), f.shape[0] // 2)
    if s < 1:
        raise ValueError("diversity needs pairs >= 1")
    values = []
    for _ in range(max(1, repeats)):
        perm = rng.permutation(f.shape[0])
        values.append(np.linalg.norm(f[perm[:s]] - f[perm[s:2 * s]], axis=-1).mean())
    return Diversity(value=float(np.mean(values)), pairs=s, repeats=max(1, repeats))


@dataclass(frozen=True)
class Interval:
    """A mean with the half-width of its 95 % confidence interval (nan with one group)."""

    mean: float
    half_width: float
    groups: int


def confidence_interval(values: np.ndarray) -> Interval:
    """Mean and 95 % Student-t half-width of independent per-group values."""
    v = np.asarray(values, np.float64).ravel()
    if v.size == 0:
        raise ValueError("no values")
    if v.size == 1:
        return Interval(float(v[0]), float("nan"), 1)
    t = _T95[v.size - 2] if v.size - 1 <= len(_T95) else 1.96
    return Interval(float(v.mean()), float(t * v.std(ddof=1) / np.sqrt(v.size)), int(v.size))


def multimodality(features: np.ndarray) -> Interval:
    """Per actor window, mean pairwise distance among its K generated samples' features.

    features: (W, K, D), K >= 2. Returns the mean over windows with a 95 % confidence
    interval across windows (the appendix reports it as mean +- half-width).
    """
    f = np.asarray(features, np.float64)
    if f.ndim != 3 or f.shape[1] < 2:
        raise ValueError(f"multimodality needs (windows, K >= 2 samples, D) features; got {f.shape}")
    d = np.linalg.norm(f[:, :, None, :] - f[:, None, :, :], axis=-1)
    iu = np.triu_indices(f.shape[1], k=1)
    per_window = d[:, iu[0], iu[1]].mean(axis=1)
    return confidence_interval(per_window)


@dataclass(frozen=True)
class Frechet:
    """Fréchet distance between Gaussian fits, with how the covariances were estimated."""

    value: float
    n_a: int
    n_b: int
    dim: int
    shrinkage: tuple[float, float]  # Ledoit-Wolf weights on the identity target (0 = none)

    @property
    def regularized(self) -> bool:
        """True when too few samples forced shrunk covariances."""
        return min(self.n_a, self.n_b) <= self.dim

    @property
    def note(self) -> str:
        """A sentence for the report saying how reliable the number is."""
        base = f"n={self.n_a} vs {self.n_b} samples in {self.dim} dims"
        if self.regularized:
            return (base + "; no more samples than dims, so the sample covariances are singular "
                    "and Ledoit-Wolf shrinkage towards a scaled identity was applied (weights "
                    f"{self.shrinkage[0]:.2f}/{self.shrinkage[1]:.2f})")
        return base


def psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    """Square root of a symmetric PSD matrix by eigen-decomposition (negative eigenvalues clipped)."""
    sym = 0.5 * (matrix + matrix.T)
    w, v = np.linalg.eigh(sym)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def ledoit_wolf(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Ledoit-Wolf shrunk covariance of samples x (n, d) and its shrinkage weight in [0, 1]."""
    n, d = x.shape
    xc = x - x.mean(0)
    emp = xc.T @ xc / n
    mu = np.trace(emp) / d
    target_gap = ((emp - mu * np.eye(d)) ** 2).sum()          # ||S - mu I||_F^2
    # Estimated variance of the sample covariance entries: mean over samples of ||x x^T - S||_F^2 / n.
    outer_sq = (np.einsum("ni,ni->n", xc, xc) ** 2).sum() / n   # mean ||x_k||^4
    spread = max((outer_sq - (emp ** 2).sum()) / n, 0.0)
    weight = 0.0 if target_gap <= 0 else float(min(spread, target_gap) / target_gap)
    return (1.0 - weight) * emp + weight * mu * np.eye(d), weight


def _gaussian(x: np.ndarray, shrink: bool) -> tuple[np.ndarray, np.ndarray, float]:
    if shrink:
        cov, weight = ledoit_wolf(x)
    else:
        cov, weight = np.cov(x, rowvar=False), 0.0
    return x.mean(0), np.atleast_2d(cov), weight


def frechet_distance(a: np.ndarray, b: np.ndarray) -> Frechet:
    """FID: |mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a^1/2 S_b S_a^1/2)^1/2) between feature sets.

    The matrix square root uses eigen-decompositions of symmetric PSD matrices only (no
    scipy): tr((S_a S_b)^1/2) = tr((S_a^1/2 S_b S_a^1/2)^1/2). When either set has no more
    samples than dimensions (singular sample covariance), both covariances are
    Ledoit-Wolf shrunk and the result says so (`regularized`, `note`).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"FID needs two (n, D) feature sets of one D; got {a.shape} and {b.shape}")
    if min(a.shape[0], b.shape[0]) < 2:
        raise ValueError(f"FID needs at least 2 samples per set; got {a.shape[0]} and {b.shape[0]}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("FID features contain NaN or inf")
    dim = a.shape[1]
    shrink = min(a.shape[0], b.shape[0]) <= dim
    mu_a, cov_a, wa = _gaussian(a, shrink)
    mu_b, cov_b, wb = _gaussian(b, shrink)
    root_a = psd_sqrt(cov_a)
    cross = psd_sqrt(root_a @ cov_b @ root_a)
    value = float(((mu_a - mu_b) ** 2).sum() + np.trace(cov_a) + np.trace(cov_b) - 2.0 * np.trace(cross))
    return Frechet(value=max(value, 0.0), n_a=a.shape[0], n_b=b.shape[0], dim=dim, shrinkage=(wa, wb))


# ---- motion quality (seams, jitter, feet, floor, keys) ------------------------------------
def frame_steps(positions: np.ndarray) -> np.ndarray:
    """One-frame step lengths (..., N-1, J) in metres of joint tracks (..., N, J, 3)."""
    positions = np.asarray(positions, np.float64)
    if positions.ndim < 3 or positions.shape[-1] != 3 or positions.shape[-3] < 2:
        raise ValueError(f"frame steps need (..., frames >= 2, joints, 3) positions; got {positions.shape}")
    return np.linalg.norm(np.diff(positions, axis=-3), axis=-1)


def mean_acceleration(positions: np.ndarray) -> float:
    """Jitter: mean ||p[n+1] - 2 p[n] + p[n-1]|| over frames and joints, in mm/frame²."""
    positions = np.asarray(positions, np.float64)
    if positions.shape[-3] < 3:
        raise ValueError("mean acceleration needs at least 3 frames")
    acc = positions[..., 2:, :, :] - 2.0 * positions[..., 1:-1, :, :] + positions[..., :-2, :, :]
    return float(np.linalg.norm(acc, axis=-1).mean() * MM)


def floor_height(actor_feet: np.ndarray, up_axis: int = 1, percentile: float = 2.0) -> np.ndarray:
    """Per foot joint (F,), the height (m) its joint sits at when the actor stands on the floor.

    `actor_feet` (N, F, 3) world positions of the actor's foot joints. A low percentile of each
    joint's heights, not the minimum, so one bad mocap frame does not sink the floor.
    """
    heights = np.asarray(actor_feet, np.float64)[..., up_axis]
    return np.percentile(heights.reshape(-1, heights.shape[-1]), percentile, axis=0)


@dataclass(frozen=True)
class FloorPenetration:
    """How far foot joints go under the floor: deepest (mm) and share of frames > 1 cm under."""

    max_depth: float
    fraction_over_1cm: float


def floor_penetration(feet: np.ndarray, floor: np.ndarray, up_axis: int = 1) -> FloorPenetration:
    """Depth of foot joints (..., N, F, 3) under per-joint floor heights `floor` (F,) (see floor_height)."""
    heights = np.asarray(feet, np.float64)[..., up_axis]
    depth = np.maximum(np.asarray(floor, np.float64) - heights, 0.0)
    per_frame = depth.max(axis=-1)
    return FloorPenetration(max_depth=float(depth.max() * MM),
                            fraction_over_1cm=float((per_frame > 0.01).mean()))


def key_step(positions: np.ndarray, keys: list[int] | np.ndarray, radius: int = 5) -> float:
    """Max one-frame joint step (mm) over the steps within `radius` frames of any key frame."""
    steps = frame_steps(positions).max(axis=-1)          # (..., N-1)
    n = steps.shape[-1]
    near = np.zeros(n, dtype=bool)
    for k in np.asarray(keys, np.int64).ravel():
        near[max(0, k - radius):min(n, k + radius)] = True  # step i joins frames i and i+1
    if not near.any():
        raise ValueError("no key frame lies inside the clip")
    return float(steps[..., near].max() * MM)


@dataclass(frozen=True)
class MotionQuality:
    """Seams, jitter, feet and bones of one motion (distances in mm, per frame at its fps)."""

    root_step_max: float
    root_step_p99: float
    root_step_spike: float
    joint_step_max: float
    joint_step_p99: float
    acceleration: float
    foot_sliding: float
    foot_contact_fraction: float
    floor_max_depth: float
    floor_fraction_over_1cm: float
    bone_std: float

    def as_dict(self) -> dict:
        """Plain dict (for report rows)."""
        return dataclasses.asdict(self)


def motion_quality(positions: np.ndarray, *, root: int, feet: np.ndarray, bones: np.ndarray,
                   floor: np.ndarray, foot_height: float = 0.05, foot_speed: float = 0.01) -> MotionQuality:
    """All seam/jitter/foot/floor/bone numbers of world joint tracks (..., N, J, 3) (metres, Y-up).

    `root` and `feet` index the joints of `positions`; `bones` (B, 2) are (child, parent)
    pairs; `floor` (len(feet),) per-foot-joint floor heights, usually the actor's (floor_height).
    Steps pool every frame and joint (over any leading axes); p99 is the 99th percentile.
    """
    positions = np.asarray(positions, np.float64)
    steps = frame_steps(positions)
    root_steps = steps[..., root]
    # a seam is one step far above both its neighbours; smooth fast travel is not
    around = np.maximum(root_steps[..., :-2], root_steps[..., 2:])
    spike = (float(np.maximum(root_steps[..., 1:-1] - around, 0.0).max() * MM)
             if root_steps.shape[-1] > 2 else 0.0)
    fs = foot_sliding(positions[..., feet, :], height_threshold=foot_height, speed_threshold=foot_speed)
    fp = floor_penetration(positions[..., feet, :], floor)
    return MotionQuality(
        root_step_max=float(root_steps.max() * MM), root_step_p99=float(np.percentile(root_steps, 99) * MM),
        root_step_spike=spike,
        joint_step_max=float(steps.max() * MM), joint_step_p99=float(np.percentile(steps, 99) * MM),
        acceleration=mean_acceleration(positions), foot_sliding=fs.value,
        foot_contact_fraction=fs.contact_fraction, floor_max_depth=fp.max_depth,
        floor_fraction_over_1cm=fp.fraction_over_1cm, bone_std=bone_length_std(positions, bones))


def stance_leg_stretch(positions: np.ndarray, legs: list[tuple[int, int, int]]) -> float:
    """How straight the standing leg is: per frame, the leg (hip, knee, ankle) whose ankle is
    lower, its hip-ankle distance over thigh + shin (their median lengths); the median over
    frames (and any leading axes) of (..., N, J, 3). Real people standing and walking: about
    0.98 (the CMU pair); a crouch is lower."""
    positions = np.asarray(positions, np.float64)
    stretch, height = [], []
    for hip, knee, ankle in legs:
        full = (np.median(np.linalg.norm(positions[..., knee, :] - positions[..., hip, :], axis=-1), axis=-1)
                + np.median(np.linalg.norm(positions[..., ankle, :] - positions[..., knee, :], axis=-1), axis=-1))
        span = np.linalg.norm(positions[..., ankle, :] - positions[..., hip, :], axis=-1)
        stretch.append(span / np.asarray(full)[..., None])
        height.append(positions[..., ankle, 1])
    lower = np.argmin(np.stack(height), axis=0)
    return float(np.median(np.take_along_axis(np.stack(stretch), lower[None], axis=0)))


def closest_approach(positions: np.ndarray, actor: np.ndarray, root: int, wrists: np.ndarray) -> tuple[float, float]:
    """(root, hands) closest approach to the actor in mm: the smallest floor-plane distance between
    the two roots, and between any wrist of one and any wrist of the other, over the clip (the mean
    of those minima over any leading axes of positions (..., N, J, 3); actor (N, J, 3))."""
    positions = np.asarray(positions, np.float64)
    actor = np.asarray(actor, np.float64)
    gap = np.linalg.norm((positions[..., root, :] - actor[:, root])[..., [0, 2]], axis=-1)
    hands = np.linalg.norm(positions[..., wrists, None, :] - actor[:, None, wrists], axis=-1)
    return float(gap.min(-1).mean() * MM), float(hands.min(axis=(-1, -2)).min(-1).mean() * MM)

