"""A steady pelvis: the hips turn about the root no more than people's do around their heading.

A walker's pelvis yaw swings a few degrees either side of where the body is heading (the CMU
walkers: 3-8°). The starter's swings 10-20° (up to 56°) around its half-second mean, and a
planted foot, whose direction is fixed for its stance, then points 25-50° off the pelvis. Each
frame's hip joints (those between the root and the thighs, the thighs' heads included) are turned
about the vertical through the root so the pelvis's yaw stays within `TWIST_DEGREES` (a soft
limit) of its mean over `MEAN_SECONDS`; the legs are solved from the turned hips afterwards.
"""
from __future__ import annotations

import numpy as np

from ..rig.tracks import smooth_tracks
from ..skeleton import Skeleton
from .travel import _wrap, facing_yaw, turned

TWIST_DEGREES = 5.0     # the pelvis's yaw stays about this close to its mean heading
MEAN_SECONDS = 0.5      # the heading: the pelvis's yaw smoothed over about this (a Gaussian sigma)
EASE_SECONDS = 0.1      # the turn back toward it eased over about this


def hip_joints(skeleton: Skeleton) -> list[int]:
    """The full-skeleton joints of the pelvis: the root's children on the way to each thigh, and the thighs."""
    out = []
    for hip in (skeleton.left_hip, skeleton.right_hip):
        j = skeleton.index(hip)
        chain = [j]
        while skeleton.parents[chain[-1]] not in (-1, skeleton.index(skeleton.root)):
            chain.append(skeleton.parents[chain[-1]])
        out += chain
    return sorted(set(out))


def steady_pelvis(x: np.ndarray, skeleton: Skeleton, fps: float, twist_degrees: float = TWIST_DEGREES,
                  mean_seconds: float = MEAN_SECONDS) -> np.ndarray:
    """One motion x (N, J, 3) whose hip joints (`hip_joints`) are turned about the vertical through the root
    so the pelvis's yaw keeps within about `twist_degrees` of its mean over `mean_seconds` (a soft limit:
    small swings are kept, large ones come down toward it); the rest of the body is unchanged."""
    x = np.asarray(x, np.float64)
    yaw = np.unwrap(facing_yaw(x, skeleton, body=False))
    mean = smooth_tracks(yaw[:, None, None], mean_seconds * fps)[:, 0, 0]
    twist = _wrap(yaw - mean)
    limit = np.radians(twist_degrees)
    kept = limit * np.tanh(twist / limit)                       # soft: ~linear below the limit, at most it
    # the correction eased over EASE_SECONDS, then changed per frame by no more than lets the
    # thighs' heads step no faster than they do anywhere in the motion (the turn adds no pop)
    wanted = smooth_tracks((kept - twist)[:, None, None], EASE_SECONDS * fps)[:, 0, 0]
    hips = hip_joints(skeleton)
    root = skeleton.index(skeleton.root)
    steps = np.linalg.norm(np.diff(x[:, hips], axis=0), axis=-1)                  # (N-1, H)
    radius = np.maximum(np.linalg.norm((x[:, hips] - x[:, [root]])[..., [0, 2]], axis=-1), 1e-3)[1:]
    rate = (np.maximum(steps.max(0) - steps, 0.0) / radius).min(-1)                # rad per frame
    correction = np.zeros(len(x))
    correction[0] = wanted[0]
    for t in range(1, len(x)):
        correction[t] = correction[t - 1] + np.clip(wanted[t] - correction[t - 1], -rate[t - 1], rate[t - 1])
    out = x.copy()
    moved = turned(x[:, [root] + hips], correction, 0)
    out[:, hips] = moved[:, 1:]
    return out
