"""Per-frame joint tracks (numpy): the low-pass the cleanup and the gait planner share."""
from __future__ import annotations

import numpy as np

UP = 1                 # world tracks are Y-up metres
FLOOR_PLANE = [0, 2]   # ... so the floor plane is x and z


def smooth_tracks(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian low-pass along frames of (N, J, 3) tracks (ends padded by repeating them)."""
    if sigma <= 0 or x.shape[0] < 3:
        return x.copy()
    radius = int(np.ceil(3 * sigma))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    out = np.zeros_like(x)
    for i, w in enumerate(taps):
        out += w * padded[i:i + x.shape[0]]
    return out


def rate_limited_above(values: np.ndarray, max_step: float) -> np.ndarray:
    """The lowest (N,) track that is >= `values` everywhere and changes by at most `max_step` per
    frame: each peak widened into a ramp (max over s of values[s] - max_step * |t - s|)."""
    v = np.asarray(values, np.float64)
    if len(v) < 2 or not np.isfinite(max_step):
        return v.copy()
    t = np.arange(len(v)) * float(max_step)
    rising = np.maximum.accumulate(v + t) - t                      # ramps down after each peak
    falling = (np.maximum.accumulate((v - t)[::-1]) + t[::-1])[::-1]   # ramps up before it
    return np.maximum(rising, falling)
