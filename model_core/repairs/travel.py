"""Forward travel: a reactor moving faster than a slow walk faces where it goes."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig.tracks import FLOOR_PLANE, dilated, smooth_tracks
from ..rotations import axis_rotation
from ..skeleton import Skeleton
from .base import RunContext, StepFix

TRAVEL_SECONDS = 0.2     # the travel direction is the root's velocity smoothed over about this (sigma)
TURN_SECONDS = 0.15      # the turn toward it eased over about this (sigma)
FREE_DEGREES = 30.0      # a facing this close to the travel is the body's own (a walk's pelvis swings)
FULL_DEGREES = 90.0      # ... and one this far off (sideways, backwards) is turned onto it fully


def facing_yaw(x: np.ndarray, skeleton: Skeleton, body: bool = True) -> np.ndarray:
    """(..., N) yaw (radians about Y, atan2 of the floor-plane x and z) of the pelvis's forward in
    motions x (..., N, J, 3): the hip joints' left-right axis crossed with up."""
    names = skeleton.body_names if body else skeleton.joint_names
    across = x[..., names.index(skeleton.left_hip), :] - x[..., names.index(skeleton.right_hip), :]
    forward = np.cross(across, np.array([0.0, 1.0, 0.0]))
    return np.arctan2(forward[..., 0], forward[..., 2])


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def travel_turn(x: np.ndarray, skeleton: Skeleton, fps: float, speed: float, free: np.ndarray | None = None,
                body: bool = True) -> np.ndarray:
    """(N,) the yaw (radians) that turns one motion x (N, J, 3) to face its travel: on frames whose root
    moves on the floor at `speed` m/s or faster (in part from 0.6x it), the part of the facing's
    deviation from the travel direction beyond FREE_DEGREES (all of it from FULL_DEGREES), eased
    over TURN_SECONDS; scaled by `free` (N,) in 0-1 (0: keyed frames, the clip so far)."""
    names = skeleton.body_names if body else skeleton.joint_names
    root = x[:, names.index(skeleton.root)][:, FLOOR_PLANE]
    velocity = smooth_tracks(np.gradient(root, axis=0)[:, None] * fps, TRAVEL_SECONDS * fps)[:, 0]
    moving = np.linalg.norm(velocity, axis=-1)
    travel = np.arctan2(velocity[:, 0], velocity[:, 1])
    deviation = _wrap(travel - facing_yaw(x, skeleton, body))
    free_rad, full_rad = np.radians(FREE_DEGREES), np.radians(FULL_DEGREES)
    share = np.clip((np.abs(deviation) - free_rad) / (full_rad - free_rad), 0.0, 1.0)
    fast = np.clip((moving - 0.6 * speed) / (0.4 * speed), 0.0, 1.0)
    weight = share * share * (3 - 2 * share) * fast
    if free is not None:
        weight = weight * free
    return _eased_angle(weight * deviation, fps)


def _eased_angle(turn: np.ndarray, fps: float) -> np.ndarray:
    """The turn track eased over TURN_SECONDS, unwrapped first so a turn near 180 degrees eases as one."""
    return smooth_tracks(np.unwrap(turn)[:, None, None], TURN_SECONDS * fps)[:, 0, 0]


def turned(x: np.ndarray, yaw: np.ndarray, pivot: int) -> np.ndarray:
    """Motion x (N, J, 3) turned by yaw (N,) radians about the vertical through joint `pivot` on each frame."""
    centre = x[:, pivot:pivot + 1]
    return centre + (x - centre) @ np.swapaxes(axis_rotation("Y", np.degrees(yaw)), -1, -2)


@dataclass(frozen=True)
class TravelForward:
    """Above `speed` m/s the reactor's body turns, about its root, to face the direction it travels
    (`travel_turn`): the network's reactor backpedals or crabs where a person walks forward. A slow
    back-off stays as the network makes it; keyed frames and a continued window's known frames are
    not turned (the turn eases out before them)."""

    speed: float = 0.7
    name: str = "forward travel"

    def begin(self, run: RunContext) -> StepFix | None:
        """The turn of one run (None when the speed is 0)."""
        if self.speed <= 0:
            return None
        skel = run.skeleton
        known = run.continues or 0
        keyed = run.mask.all(-1)
        keyed[:known] = False
        free = ~dilated(keyed, run.falloff)
        # a continued window's known frames are final: its turn starts from them within TURN_SECONDS
        ease = np.clip((np.arange(len(free)) - known + 1) / max(TURN_SECONDS * run.fps, 1.0), 0.0, 1.0)
        free = free * ease
        root = skel.body_root

        def turn(world: np.ndarray, x0: np.ndarray) -> np.ndarray:
            out = np.array(world, np.float64, copy=True)
            for k in range(len(out)):
                out[k] = turned(out[k], travel_turn(out[k], skel, run.fps, self.speed, free), root)
            return out
        return turn
