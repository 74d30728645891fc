"""Pinned wrists reached with the arm's bones kept (numpy): the sampler's repair and the cleanup's.

A pin (say, the reactor's wrist on the partner's hand) met by moving the wrist alone stretches
the forearm wherever the body stands farther away than an arm. `step_toward_pins` moves the
whole body on the floor plane toward pinned wrists it cannot reach, walking over in time to be
there; `reach_pins` then bends each pinned arm onto its pin by two-bone IK, the hand's joints
carried with the wrist. `ReachPins` runs both on the sampler's estimate at every body step.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig.solve import chain_lengths, ease_to_targets, steady_bend, two_bone_ik
from ..rig.tracks import FLOOR_PLANE, UP, dilated, follow_at_most, rate_limited_above, smooth_tracks
from ..skeleton import Skeleton
from .base import RunContext, StepFix
from .pace import RootPace

ARM_REACH = 0.98        # of upper + lower arm: the farthest a pin is reached with the elbow bent
APPROACH_SPEED = RootPace().approach   # m/s: the body walks over to (and back from) a pin out of reach
EASE_SECONDS = 0.1      # the walk's start and end eased over about this (a Gaussian sigma)
DOWN = np.array([0.0, -1.0, 0.0])   # where an elbow bends when its own bend gives no side


def arm_chains(skeleton: Skeleton, body_only: bool) -> list[tuple[int, int, int]]:
    """(shoulder, elbow, wrist) of both arms, as indices into the body array or the full array."""
    names = skeleton.body_names if body_only else skeleton.joint_names
    return [tuple(names.index(n) for n in side[-3:]) for side in (skeleton.left_arm, skeleton.right_arm)]


def _held(mask: np.ndarray, shoulder: int, wrist: int) -> np.ndarray:
    """(N,) frames where the wrist is pinned and its shoulder is free (a keyed pose moves neither)."""
    return mask[:, wrist] & ~mask[:, shoulder]


def _pinned(arms, mask: np.ndarray) -> list[tuple[int, int, int]]:
    return [arm for arm in arms if _held(mask, arm[0], arm[2]).any()]


def _goals(x: np.ndarray, arm: tuple[int, int, int], mask: np.ndarray, targets: np.ndarray,
           falloff: int) -> tuple[np.ndarray, np.ndarray]:
    """(goal (N, 3), active (N,)): where the arm's wrist is to be — on its pin, and on the way
    there over the `falloff` frames around it (the pin's eased residual)."""
    shoulder, _, wrist = arm
    held = np.zeros_like(mask)
    held[:, wrist] = _held(mask, shoulder, wrist)
    goal = ease_to_targets(x, held, targets, falloff)[:, wrist]
    return goal, np.linalg.norm(goal - x[:, wrist], axis=-1) > 0


def step_toward_pins(x: np.ndarray, arms: list[tuple[int, int, int]], mask: np.ndarray, targets: np.ndarray,
                     fps: float, falloff: int, release: tuple[int, np.ndarray] | None = None,
                     speed: float = APPROACH_SPEED) -> np.ndarray:
    """One motion x (N, J, 3) shifted on the floor plane, all joints alike, so that each pinned
    wrist (mask (N, J), targets (N, J, 3)) is within reach of its shoulder, on its pin and on
    the `falloff` frames it is eased there. The shift grows and shrinks at `speed` m/s
    (`tracks.rate_limited_above`), so the body walks over instead of jumping. Frames whose shoulder is
    constrained too (a keyed pose) are the constraint's, not the arm's. release (root joint,
    cap (N,) m/frame): after each pin the root moves no faster than the cap (`release_at_most`):
    the shift shrinking adds to the body's own pace, and together they would turn a walk back
    into a run."""
    pinned = _pinned(arms, mask)
    if release is not None and pinned:
        held = np.any([_held(mask, s, w) for s, _, w in pinned], axis=0)
        return release_at_most(_step_toward(x, arms, mask, targets, fps, falloff, speed), held, falloff, *release)
    return _step_toward(x, arms, mask, targets, fps, falloff, speed)


def release_at_most(x: np.ndarray, held: np.ndarray, falloff: int, root: int, cap: np.ndarray) -> np.ndarray:
    """One motion x (N, J, 3) whose root, after each span of `held` frames (and `falloff` more),
    moves on the floor plane at most cap[t] onto frame t until it is back on its own path (all
    joints alike; `tracks.follow_at_most`), up to the next span."""
    near = dilated(held, falloff)
    out = x.copy()
    n, t = len(x), 0
    while t < n:
        if not near[t]:
            t += 1
            continue
        end = t
        while end < n and near[end]:
            end += 1
        stop = end
        while stop < n and not near[stop]:
            stop += 1
        if end < n:   # from the span's last frame to the next span (or the clip's end)
            path = out[end - 1:stop, root][:, FLOOR_PLANE]
            out[end - 1:stop][..., FLOOR_PLANE] += (follow_at_most(path, cap[end - 1:stop]) - path)[:, None]
        t = stop
    return out


def _step_toward(x: np.ndarray, arms, mask: np.ndarray, targets: np.ndarray, fps: float, falloff: int,
                 speed: float) -> np.ndarray:
    gaps = []                                   # per pinned arm: (frames, floor-plane gap, allowed)
    need = np.zeros((len(x), 2))
    for shoulder, elbow, wrist in _pinned(arms, mask):
        upper, lower = chain_lengths(x, shoulder, elbow, wrist)
        goal, held = _goals(x, (shoulder, elbow, wrist), mask, targets, falloff)
        d = goal - x[:, shoulder]
        flat = d[:, FLOOR_PLANE]
        far = np.linalg.norm(flat, axis=-1)
        within = np.sqrt(np.maximum((ARM_REACH * (upper + lower)) ** 2 - d[:, UP] ** 2, 0.0))
        gaps.append((held, flat, within))
        excess = np.where(held, np.maximum(far - within, 0.0), 0.0)
        step = flat * (excess / np.maximum(far, 1e-9))[:, None]
        longer = np.linalg.norm(step, axis=-1) > np.linalg.norm(need, axis=-1)
        need = np.where(longer[:, None], step, need)
    if not np.abs(need).max(initial=0.0) > 0:
        return x
    # one heading, turning slowly; how far along it the body must go for every pinned wrist
    heading = smooth_tracks(need[:, None], 0.5 * fps)[:, 0]
    heading /= np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-9)
    size = np.zeros(len(x))
    for held, flat, within in gaps:
        along = (flat * heading).sum(-1)
        rest = (flat ** 2).sum(-1) - within ** 2               # > 0: out of reach where it stands
        disc = along ** 2 - rest
        go = np.where(disc >= 0, along - np.sqrt(np.maximum(disc, 0.0)), along)   # else: as near as it gets
        size = np.maximum(size, np.where(held & (rest > 0), np.maximum(go, 0.0), 0.0))
    # the walk's start eased; where easing would cut a corner short of the need, the need wins
    # (both change by at most the pace per frame, so their maximum does too)
    walk = rate_limited_above(size, RootPace.per_frame(speed, fps))
    size = np.maximum(smooth_tracks(walk[:, None, None], EASE_SECONDS * fps)[:, 0, 0], walk)
    out = x.copy()
    out[..., FLOOR_PLANE] += (size[:, None] * heading)[:, None]
    return out


def pin_drop_need(x: np.ndarray, arms: list[tuple[int, int, int]], mask: np.ndarray, targets: np.ndarray,
                  falloff: int) -> np.ndarray:
    """(N,) how far the body must come down for each pinned wrist below its shoulder to be within
    the arm's reach where it stands (on its pin and on the way there): a pin lower than an arm
    hangs (the demo's hanging hand, 27 mm below an upright reactor's reach) is reached by
    bending the knees (the cleanup lowers the body, its leg IK bends them) instead of stretching
    the forearm."""
    need = np.zeros(len(x))
    for shoulder, elbow, wrist in _pinned(arms, mask):
        reach = ARM_REACH * sum(chain_lengths(x, shoulder, elbow, wrist))
        goal, active = _goals(x, (shoulder, elbow, wrist), mask, targets, falloff)
        d = goal - x[:, shoulder]
        below = -d[:, UP] - np.sqrt(np.maximum(reach ** 2 - (d[:, FLOOR_PLANE] ** 2).sum(-1), 0.0))
        need = np.maximum(need, np.where(active, np.maximum(below, 0.0), 0.0))
    return need


def reach_pins(x: np.ndarray, arms: list[tuple[int, int, int]], mask: np.ndarray, targets: np.ndarray,
               falloff: int, carried: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """One motion x (N, J, 3) with each pinned wrist put on its pin by two-bone arm IK (shoulder
    fixed, elbow bend direction and the clip's median bone lengths kept), and on the `falloff`
    frames around a pin on the way there (the pin's eased residual), so the elbow does not
    snap; `carried` maps a wrist to the joints that move with it (the hand). A pin out of
    reach is approached along the straight arm."""
    out = x.copy()
    for shoulder, elbow, wrist in _pinned(arms, mask):
        upper, lower = chain_lengths(x, shoulder, elbow, wrist)
        goal, active = _goals(x, (shoulder, elbow, wrist), mask, targets, falloff)
        pinned = active[:, None]
        # the elbow bends where the model bent it, smoothed: a constraint's edge often has the
        # model's elbow on the other side for a frame, and the IK would flip with it
        bend = steady_bend(x[:, shoulder], goal, x[:, elbow] - 0.5 * (x[:, shoulder] + goal), max(falloff, 2) / 2, DOWN)
        new_elbow, new_wrist = two_bone_ik(x[:, shoulder], x[:, elbow], x[:, wrist], goal, upper, lower, pole=bend)
        moved = np.where(pinned, new_wrist - x[:, wrist], 0.0)
        out[:, elbow] = np.where(pinned, new_elbow, x[:, elbow])
        out[:, wrist] = x[:, wrist] + moved
        hand = (carried or {}).get(wrist)
        if hand is not None and len(hand):
            out[:, hand] += moved[:, None]
    return out


def hand_joints_by_wrist(skeleton: Skeleton) -> dict[int, np.ndarray]:
    """Full-array wrist index -> the full-array indices of its hand's joints."""
    wrists = skeleton.body_indices[skeleton.hand_wrist_in_body]
    return {int(w): skeleton.hand_indices[wrists == w] for w in np.unique(wrists)}


@dataclass(frozen=True)
class ReachPins:
    """Pinned wrists reached at every body step: the body walks over to a pin out of reach at the
    pace's `approach` speed and, after the pin, no faster than the pace allows; the arm bends onto
    the pin (`step_toward_pins`, then `reach_pins`)."""

    pace: RootPace
    name: str = "reach to pins"

    def begin(self, run: RunContext) -> StepFix | None:
        """The reach of one run (None without a pin or key on the body)."""
        pins, goals = run.body_mask, run.body_targets
        if not pins.any():
            return None
        arms = arm_chains(run.skeleton, body_only=True)
        cap = self.pace.run_cap(run) if self.pace.bounded else None
        release = None if cap is None else (run.skeleton.body_root, cap)
        fps, falloff, speed = run.fps, run.falloff, self.pace.approach

        def reach(world, x0):
            return np.stack([reach_pins(step_toward_pins(w, arms, pins, goals, fps, falloff, release, speed),
                                        arms, pins, goals, falloff) for w in world])
        return reach

