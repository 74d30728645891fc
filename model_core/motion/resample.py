"""Time resampling of joint-position tracks and constraints (linear in time)."""
from __future__ import annotations

import numpy as np


def frame_times(n: int, src_fps: float, dst_fps: float, cover: bool = False) -> np.ndarray:
    """Fractional source-frame index of each target frame over the clip's time span.

    cover=False stops at the last target frame inside the clip; cover=True adds one more so
    the clip's last source frame lies between two target frames (its index is clamped).
    """
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"frame rates must be positive, got {src_fps} and {dst_fps}")
    if n < 1:
        raise ValueError("cannot resample an empty clip")
    span = (n - 1) * dst_fps / src_fps
    m = (int(np.ceil(span - 1e-6)) if cover else int(np.floor(span + 1e-6))) + 1
    return np.minimum(np.arange(m) * (src_fps / dst_fps), n - 1)


def resample(positions: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Resample (N, ...) frames from src_fps to dst_fps over the same time span."""
    positions = np.asarray(positions)
    n = positions.shape[0]
    times = frame_times(n, src_fps, dst_fps)
    if abs(src_fps - dst_fps) < 1e-9 or n == 1:
        return positions.copy()
    return sample_at(positions, times)


def sample_at(positions: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, ...) at fractional frame indices (clamped to the clip)."""
    n = positions.shape[0]
    frames = np.clip(np.asarray(frames, dtype=np.float64), 0.0, n - 1)
    lo = np.floor(frames).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (frames - lo).reshape((-1,) + (1,) * (positions.ndim - 1))
    return (1.0 - w) * positions[lo] + w * positions[hi]


def resample_constraints(mask: np.ndarray, positions: np.ndarray, src_fps: float, dst_fps: float,
                         cover: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Constraints (mask (N, J), positions (N, J, 3)) at source frames -> target frames.

    A joint constrained on a run of source frames (a pin) is constrained on every target
    frame inside the run, at the interpolated position. A source frame that constrains a
    joint its neighbours do not (a key, for in-betweening) moves whole to the nearest target
    frame and wins there, so every key survives as one consistent pose.
    """
    mask = np.asarray(mask, dtype=bool)
    positions = np.asarray(positions, dtype=np.float64)
    n = mask.shape[0]
    times = frame_times(n, src_fps, dst_fps, cover)
    lo = np.floor(times).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (times - lo)[:, None, None]
    new_mask = mask[lo] & mask[hi]
    new_pos = (1.0 - w) * positions[lo] + w * positions[hi]
    before = np.concatenate([mask[:1], mask[:-1]])
    after = np.concatenate([mask[1:], mask[-1:]])
    for i in np.nonzero((mask & ~(before & after)).any(axis=1))[0]:
        m = min(int(round(i * dst_fps / src_fps)), len(times) - 1)
        new_mask[m] |= mask[i]
        new_pos[m][mask[i]] = positions[i][mask[i]]
    return new_mask, new_pos
