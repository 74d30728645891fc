"""A continued window's free frames step on from the frames it shares with the clip so far."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import RunContext, StepFix


def continue_from(x: np.ndarray, known: int, goals: np.ndarray, falloff: int, root: int,
                  relocation_step: float = 0.0) -> np.ndarray:
    """A clip estimate continuing known frames: frames [0, known) become `goals`, the later ones
    are shifted so that the first of them steps on from the last known frame at its velocity.

    x (K, N, J, 3), goals (N, J, 3) (rows past `known` unused), Y up. The shift is the root's
    floor-plane offset, carried on and shrinking by `relocation_step` m a frame once the pace
    has eased up over the falloff (the body walks over to where the network puts it at that
    pace instead of being dragged there; 0 carries it to the end); plus each joint's remaining
    offset and the difference between the network's first step and the known frames' last
    one (growing by that step a frame), both eased out over `falloff` frames (raised cosine).
    The whole estimate moves, not only the known frames' residual: the x0 network copies its
    input with an error floor (~50 mm at low noise), so starting the free frames from its
    estimate of the known ones leaves a jump where that estimate and its continuation disagree.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    out[:, :known] = goals[:known]
    if known <= 0 or known >= out.shape[1]:
        return out
    velocity = goals[known - 1] - goals[known - 2] if known >= 2 else 0.0
    offset = goals[known - 1] + velocity - out[:, known]                         # (K, J, 3)
    carried = np.zeros_like(offset)
    carried[..., [0, 2]] = offset[:, root, None][..., [0, 2]]
    i = np.arange(out.shape[1] - known)
    fade = np.where(i < falloff, 0.5 * (1.0 + np.cos(np.pi * i / max(falloff, 1))), 0.0)
    size = np.linalg.norm(carried[:, 0], axis=-1)                               # (K,)
    # how far the body has walked over by frame i: its pace eases up to relocation_step over
    # the falloff (a step change of velocity at every join otherwise)
    ramp = np.where(i < falloff, i ** 2 / (2.0 * max(falloff, 1)), i - falloff / 2.0)
    keep = np.clip(1.0 - relocation_step * ramp[None] / np.maximum(size[:, None], 1e-12), 0.0, 1.0)  # (K, F)
    # the network's own first step off the join becomes the known frames' step too, eased out
    # with the rest, so the velocity carries on through the join (not only the position)
    turn = np.zeros_like(offset)
    if out.shape[1] - known >= 2:
        turn = velocity - (out[:, known + 1] - out[:, known])
    out[:, known:] += (keep[..., None, None] * carried[:, None]
                       + fade[None, :, None, None] * ((offset - carried)[:, None]
                                                      + i[None, :, None, None] * turn[:, None]))
    return out


@dataclass(frozen=True)
class JoinContinuedWindow:
    """A continued window meets its known frames and carries their position and velocity on into
    its free frames (`continue_from`); the carried offset shrinks at `walk` m/s (0: kept)."""

    walk: float = 0.0
    name: str = "continued-window join"

    def begin(self, run: RunContext) -> StepFix | None:
        """The join of a continued window (None for fused windows)."""
        if run.continues is None:
            return None
        goals, root, step = run.body_targets, run.skeleton.body_root, self.walk / run.fps
        return lambda world, x0: continue_from(world, run.continues, goals, run.falloff, root, step)
