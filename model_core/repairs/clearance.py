"""Clearance: the reactor's torso keeps out of the actor's, stepping aside in time."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig.solve import segment_closest_points
from ..rig.tracks import FLOOR_PLANE, dilated, rate_limited_above, smooth_tracks
from ..skeleton import Skeleton
from .base import RunContext, StepFix

PASSING_SPEED = 0.3     # m/s: an actor faster than this is passed beside (the reactor steps aside)
EASE_SECONDS = 0.15     # the step aside's start and end eased over about this (a Gaussian sigma)


def torso_segments(x: np.ndarray, skeleton: Skeleton, body: bool) -> tuple[np.ndarray, np.ndarray]:
    """(hips, neck) tracks (..., N, 3) of motions x (..., N, J, 3): the torso's centre line."""
    names = skeleton.body_names if body else skeleton.joint_names
    return x[..., names.index(skeleton.root), :], x[..., names.index("Neck"), :]


def _encounters(short: np.ndarray, margin: int) -> list[tuple[int, int]]:
    """(start, stop) of the runs of frames within `margin` of a frame that is too close."""
    near = dilated(short, margin)
    edges = np.diff(np.concatenate([[0], near.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def clearance_shift(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton, clearance: float,
                    speed: float, fps: float, body: bool = True, known: int = 0) -> np.ndarray:
    """(N, 2) floor-plane shift that keeps one reactor motion's torso centre line (N, J, 3) at least
    `clearance` m from the actor's (N, J_A, 3) on every frame after `known`.

    Each encounter (a run of frames too close, widened by the time it takes to step aside) gets one
    direction: across the actor's path, on the side the reactor already stands, where the actor
    passes faster than PASSING_SPEED; else straight away from the actor. The shift along it is the
    least that restores the clearance on each frame, grown and shrunk at `speed` m/s (so the reactor
    starts stepping aside before the actor arrives), its start and end eased."""
    r_hips, r_neck = torso_segments(reactor, skeleton, body)
    a_hips, a_neck = torso_segments(actor, skeleton, False)
    on_r, on_a = segment_closest_points(r_hips, r_neck, a_hips, a_neck)
    gap = (on_r - on_a)[:, FLOOR_PLANE]                                    # (N, 2) actor -> reactor
    short = np.linalg.norm(gap, axis=-1) < clearance
    short[:known] = False
    shift = np.zeros((len(reactor), 2))
    if not short.any():
        return shift
    step = speed / fps
    margin = int(np.ceil(clearance / step)) + 1
    actor_path = a_hips[:, FLOOR_PLANE]
    for start, stop in _encounters(short, margin):
        frames = slice(start, stop)
        travel = actor_path[min(stop, len(actor_path) - 1)] - actor_path[start]
        duration = max(stop - 1 - start, 1) / fps
        if np.linalg.norm(travel) / duration > PASSING_SPEED:
            along = travel / np.linalg.norm(travel)
            across = np.array([-along[1], along[0]])
            side = np.sign((gap[frames] @ across).mean()) or 1.0
            direction = side * across
        else:
            away = gap[frames] / np.maximum(np.linalg.norm(gap[frames], axis=-1, keepdims=True), 1e-9)
            mean = away.mean(axis=0)
            direction = mean / max(np.linalg.norm(mean), 1e-9) if np.linalg.norm(mean) > 1e-6 else np.array([1.0, 0.0])
        # the least s >= 0 with |gap + s * direction| >= clearance on the frames that are too close;
        # the closest points slide along leaning torsos as the body moves, so it is solved again
        # from where the shift puts them
        need = np.zeros(stop - start)
        for _ in range(4):
            shifted = np.zeros((stop - start, 3))
            shifted[:, FLOOR_PLANE] = need[:, None] * direction
            on_r, on_a = segment_closest_points(r_hips[frames] + shifted, r_neck[frames] + shifted,
                                                a_hips[frames], a_neck[frames])
            h = (on_r - on_a)[:, FLOOR_PLANE]
            along_gap = h @ direction
            disc = along_gap ** 2 - (h ** 2).sum(-1) + clearance ** 2
            more = np.where(short[frames], np.maximum(-along_gap + np.sqrt(np.maximum(disc, 0.0)), 0.0), 0.0)
            need = need + more
            if more.max(initial=0.0) < 1e-5:
                break
        size = np.zeros(len(reactor))
        size[frames] = need
        size = rate_limited_above(size, step)
        size = np.maximum(smooth_tracks(size[:, None, None], EASE_SECONDS * fps)[:, 0, 0], size)
        if known:   # the clip so far is final: the step aside grows from it at the same pace
            size = np.minimum(size, np.maximum(np.arange(len(size)) - known + 1, 0) * step)
        shift += size[:, None] * direction
    return shift


@dataclass(frozen=True)
class KeepClearance:
    """The reactor's torso at least `clearance` m from the actor's (centre line to centre line) on every
    frame: where the network walks it into the actor, it steps aside at up to `speed` m/s
    (`clearance_shift`), the whole body moved on the floor plane, so the network denoises a reactor
    that yields."""

    clearance: float = 0.4
    speed: float = 1.0
    name: str = "clearance"

    def begin(self, run: RunContext) -> StepFix | None:
        """The clearance keeper of one run (None when the clearance is 0)."""
        if self.clearance <= 0:
            return None
        skel, actor, known = run.skeleton, run.actor, run.continues or 0

        def keep(world: np.ndarray, x0: np.ndarray) -> np.ndarray:
            out = np.array(world, np.float64, copy=True)
            for k in range(len(out)):
                shift = clearance_shift(out[k], actor, skel, self.clearance, self.speed, run.fps, True, known)
                out[k][..., FLOOR_PLANE] += shift[:, None]
            return out
        return keep
