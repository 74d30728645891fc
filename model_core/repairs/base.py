"""What a repair is: a named step the sampler runs on its world estimate after each body step."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from ..skeleton import Skeleton

StepFix = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(world (K, N, J_B, 3) fused body estimate, x0 (K, Wn, W, J_B, 3) each window's own estimate)
-> the repaired world estimate, same shape (world model space: Y-up metres)."""


@dataclass(frozen=True)
class RunContext:
    """What the repairs of one sampling run may read; every array is on the run's (padded) frames."""

    skeleton: Skeleton
    fps: float                       # the model's frame rate
    actor: np.ndarray                # (N, J, 3) the actor, world model space
    mask: np.ndarray                 # (N, J) bool: pinned/keyed joints (a continued window: its known frames too)
    targets: np.ndarray              # (N, J, 3) their positions
    falloff: int                     # frames a constraint's residual eases over (sampler.constraint_falloff)
    continues: int | None            # a continued window: frames it shares with the clip so far; None: fused windows
    clip_actor: np.ndarray           # (F, J, 3) the whole clip's actor (a continued window is one window of it)
    windows: Any = None              # sampler.ClipWindows of a fused run (None for a continued window)

    @property
    def body_mask(self) -> np.ndarray:
        """(N, J_B) the constraint mask on the body stage's joints."""
        return self.mask[:, self.skeleton.body_indices]

    @property
    def body_targets(self) -> np.ndarray:
        """(N, J_B, 3) the constraint targets on the body stage's joints."""
        return self.targets[:, self.skeleton.body_indices]


class Repair(Protocol):
    """A named correction of the body estimate at every denoising step."""

    name: str

    def begin(self, run: RunContext) -> StepFix | None:
        """The step function for one run, or None where the repair has nothing to do in it."""
        ...
