"""Root pace: how fast the reactor's root may travel on the floor plane (m/s throughout).

One idea serves the sampler's repairs and the cleanup: the reactor may always move at a slow
walk (`walk`), and above that no faster than `actor_factor` times the actor's fastest pace
nearby (`rig.tracks.actor_pace_cap`); it walks over to a pinned wrist it cannot reach at
`approach`. Speeds convert to metres per model frame here only (`per_frame`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import SamplerConfig
from ..rig.tracks import FLOOR_PLANE, PACE_SECONDS, actor_pace_cap, dilated, follow_at_most, pace, root_at_most
from .base import RunContext, StepFix


@dataclass(frozen=True)
class RootPace:
    """The reactor's travel speeds (m/s); `bounded` False leaves the root's speed free."""

    bounded: bool = True        # sampler.bound_root_speed
    walk: float = 0.5           # sampler.relocation_speed: always allowed (a slow walk)
    actor_factor: float = 1.5   # sampler.actor_pace_factor: x the actor's fastest nearby pace (0: no cap)
    approach: float = 0.5       # walking over to (and back from) a pin out of reach

    @classmethod
    def from_config(cls, cfg: SamplerConfig) -> "RootPace":
        """The pace a sampler config asks for."""
        return cls(cfg.bound_root_speed, cfg.relocation_speed, cfg.actor_pace_factor)

    @staticmethod
    def per_frame(speed: float, fps: float) -> float:
        """m/s -> m per frame at `fps`."""
        return speed / fps

    def actor_cap(self, actor_root: np.ndarray, fps: float, keyed: np.ndarray | None = None,
                  keys: np.ndarray | None = None) -> np.ndarray | None:
        """(N,) m/frame the root may move onto each frame beside the actor's root path (N, 2 floor
        plane), or None where no cap applies (unbounded, or no actor factor); between keyed root
        positions also the pace that reaches them in time."""
        if not self.bounded or self.actor_factor <= 0:
            return None
        return actor_pace_cap(actor_root, self.actor_factor, fps, self.per_frame(self.walk, fps), keyed, keys)

    def run_cap(self, run: RunContext) -> np.ndarray | None:
        """`actor_cap` on a sampling run's frames; on a pin or key and its easing the constraint sets
        the pace (no cap), and a continued window's known frames are neither a key nor moved."""
        root = run.skeleton.index(run.skeleton.root)
        mask = run.mask.copy()
        known = run.continues or 0
        mask[:known] = False
        cap = self.actor_cap(run.actor[:, root][:, FLOOR_PLANE], run.fps, mask[:, root],
                             run.targets[:, root][:, FLOOR_PLANE])
        if cap is None:
            return None
        cap[dilated(mask.any(-1), run.falloff)] = np.inf
        cap[:known] = np.inf
        return cap


def bound_fused_root(windows, x0: np.ndarray, fused: np.ndarray, root: int, floor_step: float, span: int,
                     cap: np.ndarray | None) -> np.ndarray:
    """The fused clip (K, N, J, 3) shifted on the floor plane so that its root moves, on each frame,
    no faster than the windows covering that frame move it on average (weighted like their
    positions in the cross-fade), or `floor_step` m/frame if that is more, following the
    cross-faded root wherever that is slower.

    Two windows can agree on how the reactor moves but not on where it stands (each places it
    from its own first actor frame); the cross-fade then carries it from one spot to the other
    within the overlap, faster than either window moves it. Bounded, it walks over at the
    windows' pace (at least `floor_step`: windows that stand still cannot hold it back for ever)
    and catches up with the cross-faded path where that slows. The pace is the same weighted
    mean as the position, not the fastest window's: one window striding where the others stand
    still is an outlier. A window's pace onto a frame is its displacement over `span` frames each
    side, so a root that jitters in place does not license a fast relocation; `cap` (N,) m/frame
    bounds it where windows that inpaint a pin would move the body at a run."""
    moved = np.zeros((x0.shape[0], windows.frames))
    total = np.zeros(windows.frames)
    for i, (s0, length) in enumerate(zip(windows.starts, windows.lengths)):
        path = (x0[:, i, :length, root] @ windows.rotation[i] + windows.origin[i, :length])[..., FLOOR_PLANE]
        w = windows.weight[i, 1:length]
        moved[:, s0 + 1:s0 + length] += w * pace(path, span)          # onto frames s0+1 .. s0+length-1
        total[s0 + 1:s0 + length] += w
    speed = np.maximum(moved / np.maximum(total, 1e-12), floor_step)
    if cap is not None:
        speed = np.minimum(speed, cap)
    faded = fused[:, :, root][..., FLOOR_PLANE]                           # (K, N, 2)
    bounded = np.stack([follow_at_most(path, limit) for path, limit in zip(faded, speed)])
    out = fused.copy()
    out[..., FLOOR_PLANE] += (bounded - faded)[:, :, None]
    return out


@dataclass(frozen=True)
class BoundRootPace:
    """Fused windows: the cross-faded root no faster than the windows move it; a continued window:
    its root no faster than the actor's pace allows (`RootPace.run_cap`)."""

    pace: RootPace
    name: str = "root pace"

    def begin(self, run: RunContext) -> StepFix | None:
        """The bound for one run (None when the pace is unbounded)."""
        if not self.pace.bounded:
            return None
        root, cap = run.skeleton.body_root, self.pace.run_cap(run)
        ws = run.windows
        if run.continues is None:
            if ws is None or len(ws) < 2:
                return None
            step = self.pace.per_frame(self.pace.walk, run.fps)
            span = max(1, round(PACE_SECONDS * run.fps))
            return lambda world, x0: bound_fused_root(ws, x0, world, root, step, span, cap)
        if cap is None:
            return None
        return lambda world, x0: root_at_most(world, root, cap)
