"""Footsteps for a travelling body (numpy): a planned gait in place of skating feet.

A generated body can travel with its feet gliding under it: the root moves, the legs hold a
stance. `plan_steps` gives each foot a new track made from the body's own path. While the
pelvis travels (or a standing foot has drifted too far from where the body wants it), the
feet take turns: one stays planted at a fixed spot on the floor while the other swings in a
low arc to where the pelvis will be at that foot's next mid-stance, so the body passes over
each planted foot. The cadence grows with speed as a person's does (`cadence`: 1.5 steps/s
at 0.5 m/s, 2 at 1.3 m/s, 2.6 at 2.4 m/s), and the swing's share of a step grows with it
(walk to run). A planted foot the pelvis turns over by more than `PIVOT_DEGREES` pivots on
its heel with it (a person turning on the spot). Standing, both feet stay where they were
put, drawn in toward the hip where the model's stance is wider than the legs reach at its
height (`STANCE_DROP`). `reach_drop`
then lowers the pelvis where a planted foot would be out of the leg's reach, which bends the
knees as a walker's are bent; a planted foot behind the hip rolls up off its toe instead
(`heel_off`).
The leg IK of `contacts` puts each ankle on its planned target, the knee bent toward the
body's front.

Everything is in seconds, metres and m/s, so the plan means the same at any frame rate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rig.solve import chain_lengths, soft_limit
from ..rig.tracks import UP, rate_limited_above, smooth_tracks
from ..rotations import axis_rotation

CADENCE = (1.2, 0.6, 3.2)    # steps/s = a + b * speed (m/s), at most c: people's walk-to-run cadence
SWING = (0.7, 0.14, 1.1)     # a step's swing in steps = a + b * speed, at most c (> 1: a flight phase)
REACH = 0.98                 # of thigh + shin: the longest a planted leg is stretched (the CMU pair
                             # stand and walk on 0.977, `quality`'s stance leg stretch)
HEEL_OFF_SOFT = 0.035        # of thigh + shin: the heel starts to rise this far short of REACH ...
HEEL_OFF_BEHIND = 0.06       # ... on a foot this far behind the hip (blended in from under it)
MAX_DROP = 0.15              # metres the pelvis may be lowered for reach
STANCE_DROP = 0.02           # metres it may be lowered for the model's standing stance (a wider one is drawn in)
LIFT_SKEW = 0.8              # swing height peaks early (u ** skew = 0.5), as the knee flexes after toe-off
TOE_OUT_DEGREES = 15.0       # a planted foot points at most this far off the pelvis's facing (people: 5-10)
PIVOT_DEGREES = 20.0         # a planted foot pivots on its heel where the pelvis turns farther than this from it ...
PIVOT_TURNING = (45.0, 90.0)  # ... while the pelvis turns faster than this (degrees/s; all of it from the second)


@dataclass
class FootPlan:
    """One foot's planned track over a clip of N frames."""

    ankle: np.ndarray     # (N, 3) ankle target
    offsets: np.ndarray   # (N, B, 3) the joints below the ankle, relative to it
    planted: np.ndarray   # (N,) bool: the foot stands still on the floor
    knee_pole: np.ndarray  # (N, 3) unit: the pelvis's front (the knee bends toward it and the foot)
    steps: int            # how many steps it took


def cadence(speed: np.ndarray | float) -> np.ndarray:
    """Steps per second at a travelling speed (m/s)."""
    a, b, top = CADENCE
    return np.minimum(a + b * np.asarray(speed, np.float64), top)


def swing_share(speed: float) -> float:
    """How much of a step (in steps) the swinging foot is in the air at this speed."""
    a, b, top = SWING
    return float(min(a + b * speed, top))


def _smooth(track: np.ndarray, sigma: float) -> np.ndarray:
    return smooth_tracks(track.reshape(len(track), 1, -1), sigma).reshape(track.shape)


def _hysteresis(speed: np.ndarray, start: float, stop: float) -> np.ndarray:
    out, on = np.zeros(len(speed), dtype=bool), False
    for i, s in enumerate(speed):
        on = s > stop if on else s > start
        out[i] = on
    return out


@dataclass
class FootKeys:
    """Where the animator keyed (or pinned) one foot: the plan lands it there."""

    keyed: np.ndarray     # (N,) bool: the ankle is keyed on this frame
    ankle: np.ndarray     # (N, 3) its keyed position
    offsets: np.ndarray   # (N, B, 3) the keyed foot below the ankle, relative to it


KEY_GROUNDED = 0.09   # m: a keyed ankle this close to its floor level is a planted foot
KEY_LOOKAHEAD = 0.6   # s: a planted foot this long before its key, away from it, steps to it
KEY_TOLERANCE = 0.03  # m: ... unless it is already this close


def plan_steps(x: np.ndarray, legs: list[tuple[int, int, int, list[int]]], floor: dict[int, float],
               fps: float, start_speed: float, adjust_distance: float, step_height: float,
               keys: list[FootKeys] | None = None, left_first: bool = True) -> list[FootPlan]:
    """A gait for the two legs (hip, knee, ankle, joints below) of one motion x (N, J, 3), the left
    leg first unless `left_first` is False (which way is the pelvis's front).

    floor maps foot joints to their floor level; a planted foot's lowest joint stands on it.
    start_speed (m/s): the pelvis travels faster than this, so the feet walk (stopping at
    half of it); adjust_distance (m): a standing foot this far from where the body wants it
    takes a step; step_height (m): how high the foot swings on a 0.4 m step. keys (per leg):
    a foot keyed on the floor is stepped onto its key in time and stays on it over the key
    (a key in the air is left to the pins' easing).
    """
    if len(legs) != 2:
        raise ValueError(f"a gait needs two legs, got {len(legs)}")
    n = len(x)
    hips = np.stack([x[:, leg[0]] for leg in legs])                   # (2, N, 3)
    pelvis = _smooth(hips.mean(0)[:, [0, 2]], 0.1 * fps)               # (N, 2)
    across = _smooth(hips[1][:, [0, 2]] - hips[0][:, [0, 2]], 0.1 * fps)
    across /= np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-9)
    speed = np.linalg.norm(np.gradient(pelvis, axis=0), axis=-1) * fps if n > 1 else np.zeros(n)
    moving = _hysteresis(speed, start_speed, 0.5 * start_speed)
    travel = np.clip((speed - 0.5 * start_speed) / start_speed, 0.0, 1.0)
    travel = travel * travel * (3 - 2 * travel)                        # 0 standing .. 1 travelling

    # the pelvis's forward: up crossed with the left-to-right axis
    facing = np.stack([across[:, 1], -across[:, 0]], -1) * (1.0 if left_first else -1.0)
    turning = np.abs(np.gradient(np.unwrap(np.arctan2(facing[:, 0], facing[:, 1])))) * fps if n > 1 else np.zeros(n)
    slow, fast = np.radians(PIVOT_TURNING)
    pivot = np.clip((turning - slow) / (fast - slow), 0.0, 1.0)      # 0 walking straight .. 1 turning round
    feet = _wanted_feet(x, legs, floor, pelvis, across, travel, fps, facing)

    track = [np.zeros((n, 3)) for _ in legs]
    held = [np.zeros((n,) + f[2].shape[1:]) for f in feet]
    planted = [np.zeros(n, dtype=bool) for _ in legs]
    spot = [np.array([x[0, leg[2], 0], f[1][0], x[0, leg[2], 2]]) for leg, f in zip(legs, feet)]
    shape = [f[2][0].copy() for f in feet]
    swing: list[dict | None] = [None, None]
    phase, next_lift, next_leg, was_needed, steps = 0.0, 0.0, 0, False, [0, 0]

    grounded = [np.zeros(n, dtype=bool) for _ in legs]
    if keys is not None:
        for k, (leg, key) in enumerate(zip(legs, keys)):
            grounded[k] = key.keyed & (key.ankle[:, UP] - floor[leg[2]] < KEY_GROUNDED)
    key_frames = [np.nonzero(g)[0] for g in grounded]
    lookahead = max(1, int(round(KEY_LOOKAHEAD * fps)))

    def next_key(leg: int, after: int, until: int) -> int | None:
        frames = key_frames[leg]
        i = int(np.searchsorted(frames, after, side="right"))
        return int(frames[i]) if i < len(frames) and frames[i] <= until else None

    def aim(leg: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
        frame = min(max(frame, 0), n - 1)
        want, ankle_y, offsets = feet[leg]
        return np.array([want[frame, 0], ankle_y[frame], want[frame, 1]]), offsets[frame]

    for t in range(n):
        error = [np.linalg.norm(spot[k][[0, 2]] - feet[k][0][t]) for k in range(2)]
        to_key = []
        for k in range(2):
            key = next_key(k, t, t + lookahead) if swing[k] is None else None
            to_key.append(key is not None and np.linalg.norm((spot[k] - keys[k].ankle[key])[[0, 2]]) > KEY_TOLERANCE)
        swinging = any(s is not None for s in swing)
        needed = bool(moving[t]) or swinging or max(error) > adjust_distance or any(to_key)
        if needed and not was_needed and not swinging:
            # (re)starting from a stand: a foot keyed elsewhere goes first, else the foot
            # farther from where it will be wanted
            ahead_frame = t + int(round(0.5 * fps))
            far = [np.linalg.norm(spot[k] - aim(k, ahead_frame)[0]) for k in range(2)]
            next_leg = int(np.argmax(to_key)) if any(to_key) else int(np.argmax(far))
            next_lift = phase + 0.15
        was_needed = needed
        rate = float(cadence(speed[t]))
        if needed:
            phase += rate / fps
        if needed and phase >= next_lift and swing[next_leg] is None:
            share = swing_share(speed[t])
            stance = max(2.0 - share, 0.5)
            half_stance = 0.5 * stance / rate * fps
            mid_stance = t + int(round((next_lift + share - phase) / rate * fps + half_stance))
            key = next_key(next_leg, t, mid_stance + int(round(half_stance)))
            if key is not None:   # keyed on the floor during this stance: land on the key
                to, to_shape = keys[next_leg].ankle[key].copy(), keys[next_leg].offsets[key]
            else:
                to, to_shape = aim(next_leg, mid_stance)
            swing[next_leg] = dict(start=next_lift, end=next_lift + share, frm=spot[next_leg].copy(),
                                   to=to, frm_shape=shape[next_leg].copy(), to_shape=to_shape)
            next_leg, next_lift = 1 - next_leg, next_lift + 1.0
        for k in range(2):
            s = swing[k]
            if s is None:
                # a body turning round over a planted foot turns the foot with it (a heel pivot)
                # beyond PIVOT_DEGREES, and the foot keeps the pivot; held fixed, a turn of 100
                # degrees in a second leaves the toes 60-75 degrees off the pelvis until the next
                # step; a walk's pelvis sway turns too slowly to pivot (its toes would slide)
                if len(shape[k]) and pivot[t] > 0:
                    shape[k] = toward_facing(shape[k][None], facing[t][None], PIVOT_DEGREES, pivot[t])[0]
                track[k][t], held[k][t], planted[k][t] = spot[k], shape[k], True
                continue
            u = min(max((phase - s["start"]) / (s["end"] - s["start"]), 0.0), 1.0)
            ease = u * u * (3 - 2 * u)
            pos = s["frm"] + (s["to"] - s["frm"]) * ease
            length = np.linalg.norm((s["to"] - s["frm"])[[0, 2]])
            # sin squared: the foot leaves and meets the floor without vertical speed (a plain
            # sine of u ** skew has an infinite slope at u = 0 and lifted the ankle 4-6 cm in a
            # swing's first frame, which popped the knee)
            pos[UP] += step_height * float(np.clip(length / 0.4, 0.3, 1.5)) * np.sin(np.pi * u ** LIFT_SKEW) ** 2
            track[k][t], held[k][t] = pos, s["frm_shape"] + (s["to_shape"] - s["frm_shape"]) * ease
            if u >= 1.0:
                spot[k], shape[k], swing[k] = s["to"], s["to_shape"], None
                planted[k][t] = True
                steps[k] += 1
    front = np.stack([facing[:, 0], np.zeros(n), facing[:, 1]], -1)   # the pelvis's, not the model's toes
    return [FootPlan(track[k], held[k], planted[k], front, steps[k]) for k in range(2)]


def _wanted_feet(x: np.ndarray, legs: list[tuple[int, int, int, list[int]]], floor: dict[int, float],
                 pelvis: np.ndarray, across: np.ndarray, travel: np.ndarray, fps: float,
                 facing: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per leg, where the body wants the planted foot on each frame: (xz (N, 2), ankle height
    (N,), foot joints below the ankle relative to it (N, B, 3)). Under its hip, a little wider
    or narrower as the model stands, while travelling (`travel` 1); the model's own stance,
    forward offset included, while standing (`travel` 0); the foot pointing within TOE_OUT_DEGREES
    of the pelvis's `facing` (N, 2)."""
    n = len(x)
    hips = np.stack([x[:, leg[0]] for leg in legs])
    half_width = 0.5 * float(np.median(np.linalg.norm(hips[1] - hips[0], axis=-1)))
    ahead = np.stack([-across[:, 1], across[:, 0]], -1)               # any fixed turn of `across`
    feet = []
    for leg_i, (hip, knee, ankle, below) in enumerate(legs):
        contact = [ankle] + [b for b in below if b in floor]
        low = np.stack([x[:, j, UP] - floor.get(j, floor[ankle]) for j in contact], -1).min(-1)
        rel = x[:, ankle, [0, 2]] - pelvis
        side = _smooth((rel * across).sum(-1), 0.3 * fps)
        fore = _smooth((rel * ahead).sum(-1), 0.3 * fps)
        sign = 1.0 if leg_i == 1 else -1.0                             # across points from leg 0 to leg 1
        side_travel = sign * np.clip(sign * side, 0.8 * half_width, 1.2 * half_width)
        side_stand = sign * np.clip(sign * side, 0.6 * half_width, 3.0 * half_width)
        side = travel * side_travel + (1 - travel) * side_stand
        want = pelvis + across * side[:, None] + ahead * ((1 - travel) * fore)[:, None]
        offsets = x[:, below] - x[:, ankle:ankle + 1]
        if below:   # the foot points where the pelvis faces, within a natural turn-out
            offsets = toward_facing(offsets, facing, TOE_OUT_DEGREES)
        if below and below[0] in floor:   # planted flat: ankle and toe at their floor levels
            ankle_y = np.full(n, floor[ankle])
            offsets = flat_foot(offsets, floor[below[0]] - floor[ankle])
        else:
            ankle_y = x[:, ankle, UP] - low                            # lowest foot joint on the floor
        # a stance wider than the legs reach at the body's height (a floating lunge) comes in
        # toward the hip: the pelvis keeps its height instead of dropping into a crouch
        within = _horizontal_reach(x, hip, knee, ankle, ankle_y + STANCE_DROP)
        rel = want - x[:, hip][:, [0, 2]]
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        want = np.where(dist > within[:, None], x[:, hip][:, [0, 2]] + rel * within[:, None] / np.maximum(dist, 1e-9), want)
        feet.append((want, ankle_y, offsets))
    return feet


def _horizontal_reach(x: np.ndarray, hip: int, knee: int, ankle: int, ankle_y: np.ndarray) -> np.ndarray:
    """(N,) how far from under its hip (on the floor plane) a leg of x reaches an ankle at
    height ankle_y (N,), stretched to REACH."""
    upper, lower = chain_lengths(x, hip, knee, ankle)
    vertical = x[:, hip, UP] - ankle_y
    return np.sqrt(np.maximum((REACH * (upper + lower)) ** 2 - vertical ** 2, 0.0))


def reach_drop(x: np.ndarray, legs: list[tuple[int, int, int, list[int]]], plans: list[FootPlan | None],
               fps: float, max_speed: float | np.ndarray = math.inf, also: np.ndarray | None = None) -> np.ndarray:
    """(N,) how far to lower the body so every planted foot is within its leg's reach (legs
    without a plan: none), and by `also` (N,) where something else needs it (a pin below the
    arm's reach, `reach.pin_drop_need`), eased in and out at no more than `max_speed` m/s (or
    (N,): onto each frame; the drop starts early enough to be there in time)."""
    need = np.zeros(len(x)) if also is None else np.asarray(also, np.float64).copy()
    for (hip, knee, ankle, _), plan in zip(legs, plans):
        if plan is None:
            continue
        reach = REACH * sum(chain_lengths(x, hip, knee, ankle))
        d = plan.ankle - x[:, hip]
        horizontal = np.linalg.norm(d[:, [0, 2]], axis=-1)
        vertical = -d[:, UP]
        fits = vertical - np.sqrt(np.maximum(reach ** 2 - horizontal ** 2, 0.0))
        if plan.offsets.shape[1]:   # a foot behind the hip may roll onto its toes instead (heel_off)
            toe = plan.ankle + plan.offsets[:, 0] - x[:, hip]
            foot = np.linalg.norm(plan.offsets[:, 0], axis=-1)
            behind = (d * plan.knee_pole).sum(-1) < 0
            rolled = -toe[:, UP] - np.sqrt(np.maximum((reach + 0.5 * foot) ** 2
                                                      - np.linalg.norm(toe[:, [0, 2]], axis=-1) ** 2, 0.0))
            fits = np.where(behind, np.minimum(fits, rolled), fits)
        need = np.maximum(need, np.where(plan.planted, fits, 0.0))
    need = np.clip(need, 0.0, MAX_DROP)
    span = max(1, int(round(0.1 * fps)))
    padded = np.pad(need, span, mode="edge")
    held = np.lib.stride_tricks.sliding_window_view(padded, 2 * span + 1).max(axis=1)
    held = rate_limited_above(held, np.asarray(max_speed) / fps)   # the Gaussian below keeps the rate
    return smooth_tracks(held[:, None, None], 0.1 * fps)[:, 0, 0]


def heel_roll_weight(hip: np.ndarray, ankle: np.ndarray, front: np.ndarray, leg: float) -> np.ndarray:
    """(N,) how much a foot may roll up off its toe (`heel_off`'s allowed): 0 in front of or
    under the hip (front (N, 3): the body's facing), eased up to 1 at HEEL_OFF_BEHIND * leg
    behind it, so the roll does not switch on in one frame as the foot passes under the hip."""
    behind = np.clip(-((ankle - hip) * front).sum(-1) / (HEEL_OFF_BEHIND * leg), 0.0, 1.0)
    return behind * behind * (3 - 2 * behind)


def heel_off(hip: np.ndarray, ankle: np.ndarray, offsets: np.ndarray, reach: float,
             allowed: np.ndarray, soft: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(ankle, offsets) where a foot out of reach rolls onto its toes (heel raised).

    hip/ankle (N, 3), offsets (N, B, 3) with the toe first. On `allowed` frames (N,) whose
    ankle is farther than `reach` from the hip, the ankle moves to the nearest point `reach` from the
    hip and the toe's distance from the toe, the foot turning about the toe (which stays on
    its spot); where even that cannot reach, nothing changes (the IK then straightens the leg).
    allowed may be a weight in [0, 1] (the roll blended in; the toe stays on its spot either
    way). soft (metres): the heel starts to rise `soft` short of `reach` and the ankle's
    distance eases onto it (`soft_limit`), so the knee does not stop dead when it comes up.
    """
    if not offsets.shape[1]:
        return ankle, offsets
    toe = ankle + offsets[:, 0]
    foot = np.linalg.norm(offsets[:, 0], axis=-1)
    axis = toe - hip
    d = np.linalg.norm(axis, axis=-1)
    n = axis / np.maximum(d, 1e-9)[:, None]
    wanted = np.linalg.norm(ankle - hip, axis=-1)
    limit = np.minimum(soft_limit(wanted, reach, soft), reach)      # (N,) where the ankle may be
    a = (d ** 2 + limit ** 2 - foot ** 2) / np.maximum(2 * d, 1e-9)
    radius2 = limit ** 2 - a ** 2
    weight = np.asarray(allowed, np.float64)
    roll = (weight > 0) & (wanted > limit + 1e-9) & (radius2 > 0) & (d < limit + foot)
    if not roll.any():
        return ankle, offsets
    centre = hip + a[:, None] * n
    off_axis = ankle - centre
    off_axis -= (off_axis * n).sum(-1, keepdims=True) * n
    new = centre + np.sqrt(np.maximum(radius2, 0.0))[:, None] * off_axis / np.maximum(
        np.linalg.norm(off_axis, axis=-1, keepdims=True), 1e-9)
    turned = _rotate_between(offsets[:, 0], toe - new, offsets)
    w = np.where(roll, weight, 0.0)
    ankle = ankle + w[:, None] * (new - ankle)
    offsets = offsets + w[:, None, None] * (turned - offsets)
    return ankle, offsets


def _rotate_between(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v (N, B, 3) turned per frame by the rotation taking direction a (N, 3) to b (N, 3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9)
    k = np.cross(a, b)
    s = np.linalg.norm(k, axis=-1, keepdims=True)
    c = (a * b).sum(-1, keepdims=True)
    k = k / np.maximum(s, 1e-12)
    k, s, c = k[:, None], s[:, None], c[:, None]
    return v * c + np.cross(k, v) * s + k * (k * v).sum(-1, keepdims=True) * (1 - c)


def toward_facing(offsets: np.ndarray, front: np.ndarray, limit_degrees: float,
                  share: float | np.ndarray = 1.0) -> np.ndarray:
    """Foot joints (N, B, 3) relative to the ankle, turned about the vertical so the toe (first) points
    at most `limit_degrees` off `front` (N, 2), the floor-plane direction the body faces; `share`
    (a number or (N,)) of that turn."""
    toe = offsets[:, 0][:, [0, 2]]
    toe_yaw = np.arctan2(toe[:, 0], toe[:, 1])
    off = (toe_yaw - np.arctan2(front[:, 0], front[:, 1]) + np.pi) % (2 * np.pi) - np.pi
    limit = np.radians(limit_degrees)
    turn = (np.clip(off, -limit, limit) - off) * share                # radians about the vertical
    return offsets @ np.swapaxes(axis_rotation("Y", np.degrees(turn)), -1, -2)


def flat_foot(offsets: np.ndarray, toe_rise: float) -> np.ndarray:
    """Foot joints (N, B, 3) relative to the ankle, turned so the toe (first) sits `toe_rise`
    metres above the ankle (negative: below), pointing where it pointed; bone lengths kept."""
    toe = offsets[:, 0]
    length = np.linalg.norm(toe, axis=-1)
    rise = np.clip(toe_rise, -0.95 * length, 0.95 * length)
    flat = toe.copy()
    flat[:, UP] = 0.0
    flat /= np.maximum(np.linalg.norm(flat, axis=-1, keepdims=True), 1e-9)
    flat *= np.sqrt(length ** 2 - rise ** 2)[:, None]
    flat[:, UP] = rise
    return _rotate_between(toe, flat, offsets)
