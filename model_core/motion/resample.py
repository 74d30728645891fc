"""Time resampling of joint-position tracks (linear in time, exact at shared instants)."""
from __future__ import annotations

import numpy as np


def resample(positions: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Resample (N, ...) frames from src_fps to dst_fps over the same time span."""
    positions = np.asarray(positions)
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"frame rates must be positive, got {src_fps} and {dst_fps}")
    n = positions.shape[0]
    if n == 0:
        raise ValueError("cannot resample an empty clip")
    if abs(src_fps - dst_fps) < 1e-9 or n == 1:
        return positions.copy()
    duration = (n - 1) / src_fps
    m = int(np.floor(duration * dst_fps + 1e-6)) + 1
    return sample_at(positions, np.arange(m) * (src_fps / dst_fps))


def sample_at(positions: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, ...) at fractional frame indices (clamped to the clip)."""
    n = positions.shape[0]
    frames = np.clip(np.asarray(frames, dtype=np.float64), 0.0, n - 1)
    lo = np.floor(frames).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (frames - lo).reshape((-1,) + (1,) * (positions.ndim - 1))
    return (1.0 - w) * positions[lo] + w * positions[hi]
