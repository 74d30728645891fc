"""Known frames: which frames of a training window enter the body network clean.

A model trained with `model.known_frames` > 0 sees, in that share of its windows, some frames'
true values in its noisy input: a leading run (the clip so far, when windows are sampled one
after another) or scattered keys (in-betweening). Sampling then puts the poses it knows on
those frames in clean instead of forward-noised, and the network continues them instead of
denoising its own motion beside them (forward-noised replacement leaves the free frames to be
pulled onto the keys afterwards: at every join of windows sampled in order the starter's legs
switch stance within two frames).
"""
from __future__ import annotations

import torch

LEADING_SHARE = 0.75   # of the windows with known frames: a leading run (else scattered keys)
KEY_RATE = 0.15        # scattered keys: each frame known with this probability
MIN_FREE = 4           # frames a leading run leaves free at the window's end


def draw_known_frames(batch: int, frames: int, share: float, device,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """(batch, frames) bool: the known frames of each window (none in 1 - share of them)."""
    def uniform(*shape):
        return torch.rand(shape, device=device, generator=generator)

    with_known = uniform(batch) < share
    leading = uniform(batch) < LEADING_SHARE
    longest = max(frames - MIN_FREE, 1)
    run = 1 + (uniform(batch) * longest).long().clamp(max=longest - 1)      # 1 .. longest
    lead_mask = torch.arange(frames, device=device)[None] < run[:, None]
    keys = uniform(batch, frames) < KEY_RATE
    mask = torch.where(leading[:, None], lead_mask, keys)
    return mask & with_known[:, None]
