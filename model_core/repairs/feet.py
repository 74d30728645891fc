"""Planted feet: contact detection on a foot's height and speed, and the sampler's planted-feet hold.

The helpers here (contacts, contact runs, lock easing, the knee's bend toward the toes) serve the
after-run cleanup's locked feet (`cleanup.clean_reaction`) and the `HoldPlantedFeet` repair alike,
so a foot counts as planted by one rule in both.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import CleanupConfig
from ..rig.solve import chain_lengths, two_bone_ik
from ..rig.tracks import FLOOR_PLANE, UP, smooth_tracks
from ..skeleton import Skeleton
from .base import RunContext, StepFix
from .gait import REACH


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the True runs of a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))


def detect_contacts(height: np.ndarray, speed: np.ndarray, cfg: CleanupConfig, fps: float) -> np.ndarray:
    """Planted flags (N,) from a foot's height above its floor (N,) and horizontal speed (N,) in m/s."""
    planted = np.zeros(height.shape[0], dtype=bool)
    on = False
    for i in range(height.shape[0]):
        if on:
            on = height[i] < cfg.release_height and speed[i] < cfg.release_speed
        else:
            on = height[i] < cfg.contact_height and speed[i] < cfg.contact_speed
        planted[i] = on
    for start, stop in _runs(planted):
        if stop - start < max(1, round(cfg.min_contact_seconds * fps)):
            planted[start:stop] = False
    return planted


def _planted(x: np.ndarray, ankle: int, below: list[int], level: dict[int, float], cfg: CleanupConfig,
             fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(heights (N,), planted (N,)) of one foot of motion x (N, J, 3): its lowest joint's height
    above that joint's floor `level`, and `detect_contacts` on it and the ankle's floor-plane speed."""
    joints = [ankle] + [b for b in below if b in level]
    heights = np.stack([x[:, j, UP] - level.get(j, level[ankle]) for j in joints], -1).min(-1)
    step = np.diff(x[:, ankle], axis=0, prepend=x[:1, ankle])
    step[:, UP] = 0.0
    return heights, detect_contacts(heights, np.linalg.norm(step, axis=-1) * fps, cfg, fps)


def _toe_pole(x: np.ndarray, hip: int, knee: int, ankle: int, below: list[int], target: np.ndarray,
              sigma: float) -> np.ndarray:
    """(N, 3) the direction a locked foot's knee bends toward: where the foot points on the floor
    plane (toward the ankle's target without toes), plus a little of the motion's own knee
    direction, smoothed over `sigma` frames (0: not)."""
    toward = x[:, below[0]] - x[:, ankle] if below else x[:, knee] - 0.5 * (x[:, hip] + target)
    toward = toward * [1.0 if a != UP else 0.0 for a in range(3)]
    return smooth_tracks((_unit(toward) + 0.3 * _unit(x[:, knee] - x[:, hip]))[:, None], sigma)[:, 0]


def _lock_weights(planted: np.ndarray, blend: int, eases: list[tuple[int, int]] | None = None
                  ) -> list[tuple[int, int, np.ndarray]]:
    """Per contact run: (lo, hi, weight over lo..hi) easing 0 -> 1 -> 0 around the run, over
    `blend` frames each side, or per run over eases[i] = (frames before, frames after)."""
    n, out = planted.shape[0], []
    for i, (start, stop) in enumerate(_runs(planted)):
        ease_in, ease_out = (blend, blend) if eases is None else eases[i]
        lo, hi = max(0, start - ease_in), min(n, stop + ease_out)
        f = np.arange(lo, hi)
        before = np.clip((f - (start - ease_in - 1)) / (ease_in + 1), 0, 1)
        after = np.clip(((stop + ease_out) - f) / (ease_out + 1), 0, 1)
        ramp = np.minimum(before, after)
        w = np.where((f >= start) & (f < stop), 1.0, ramp * ramp * (3 - 2 * ramp))
        out.append((lo, hi, w))
    return out


def _lock_eases(x: np.ndarray, foot: list[int], planted: np.ndarray, blend: int, max_step: float
                ) -> list[tuple[int, int]]:
    """(frames before, frames after) each contact run's lock eases in and out over: the fewest
    frames, from `blend` up to six times as many as catching up at `max_step` m/frame would
    take, whose eased foot joints (x (N, J, 3), `foot` indices) step no faster than 1.5 x
    `max_step` (a smoothstep's steepest slope is 1.5x its mean), or than 1.1 x the slowest of
    those eases where none does (a track that moves on at `max_step` is never caught up slower).
    The foot's own track moves on while the lock eases out, so the gap it closes grows with the
    ease: sized from the gap at the release alone, a foot held while the model's slides on at
    65 mm/frame would catch up at 145 mm/frame."""
    n, eases = planted.shape[0], []
    track = x[:, foot][..., FLOOR_PLANE]                                       # (N, F, 2)
    for start, stop in _runs(planted):
        spot = track[start:stop].mean(axis=0)
        gap = lambda t: float(np.linalg.norm(track[t] - spot, axis=-1).max())  # noqa: E731
        sides = []
        for edge, sign in ((start, -1), (stop - 1, 1)):
            least = max(blend, int(np.ceil(1.5 * gap(edge) / max_step)) - 1)
            tried = range(max(blend, 1), 6 * least + 1)
            peaks = np.array([_eased_peak(track, spot, edge, sign, frames, n) for frames in tried])
            best = tried[int(np.argmax(peaks <= max(1.5 * max_step, 1.1 * peaks.min())))]
            sides.append(best)
        eases.append((sides[0], sides[1]))
    return eases


def _eased_peak(track: np.ndarray, spot: np.ndarray, edge: int, sign: int, frames: int, n: int) -> float:
    """The largest floor-plane step (m/frame) of foot tracks (N, F, 2) held at `spot` on the run's
    `edge` frame and eased to their own track over `frames` frames on the `sign` side of it
    (weighted as `_lock_weights` does)."""
    t = edge + sign * np.arange(0, frames + 2)
    t = t[(t >= 0) & (t < n)]
    if len(t) < 2:
        return 0.0
    ramp = np.clip((frames + 1 - np.abs(t - edge)) / (frames + 1), 0, 1)
    w = np.where(t == edge, 1.0, ramp * ramp * (3 - 2 * ramp))[:, None, None]
    eased = (1 - w) * track[t] + w * spot
    return float(np.linalg.norm(np.diff(eased, axis=0), axis=-1).max())


def leg_chains(skeleton: Skeleton) -> list[tuple[int, int, int, list[int]]]:
    """Per leg: (hip, knee, ankle, joints below the ankle), from the skeleton's foot joints."""
    feet = set(skeleton.feet)
    legs = []
    for name in skeleton.feet:
        j = skeleton.index(name)
        parent = skeleton.parents[j]
        if parent >= 0 and skeleton.joint_names[parent] in feet:
            continue  # a toe: handled with its ankle
        knee = skeleton.parents[j]
        hip = skeleton.parents[knee] if knee >= 0 else -1
        if hip < 0:
            raise ValueError(f"skeleton {skeleton.name!r}: foot {name!r} has no knee and hip above it")
        below = [k for k in range(skeleton.num_joints) if skeleton.descends(k, j)]
        legs.append((hip, knee, j, below))
    return legs


def _body_index(skeleton: Skeleton) -> dict[int, int]:
    """Skeleton joint -> its index in the body array (the sampler's body stage)."""
    return {int(j): i for i, j in enumerate(skeleton.body_indices)}


def body_leg_chains(skeleton: Skeleton) -> list[tuple[int, int, int, list[int]]]:
    """`leg_chains` as indices into the body array (the sampler's body stage)."""
    at = _body_index(skeleton)
    return [(at[h], at[k], at[a], [at[b] for b in below if b in at]) for h, k, a, below in leg_chains(skeleton)]


def body_floor_levels(skeleton: Skeleton, floor: np.ndarray) -> dict[int, float]:
    """The floor height of each of the skeleton's feet joints (floor (F,), `skeleton.feet` order)
    keyed by its index in the body array, as `hold_planted_feet` takes them."""
    at = _body_index(skeleton)
    return {at[int(j)]: float(h) for j, h in zip(skeleton.indices(skeleton.feet), floor) if int(j) in at}


def hold_planted_feet(x: np.ndarray, legs: list[tuple[int, int, int, list[int]]], level: dict[int, float],
                      known: int, cfg: CleanupConfig, fps: float) -> np.ndarray:
    """Motions x (K, N, J, 3) with each foot the motion plants (within the contact height of its
    floor `level` (joint -> height) and slow, `detect_contacts`) held still on the floor plane
    while planted, eased in and out as the cleanup's lock is, the leg re-solved by two-bone IK
    on those frames (bones kept, the knee bent toward the toes); a foot the hip leaves beyond
    REACH of the leg is released (held on, the network's walk dragged its legs behind it at full
    reach). Frames before `known` (the clip so far) are kept; a contact running on from them
    stays where they left the foot. The sampler's network creeps its planted feet by a few mm
    a frame (4.6 mm/frame beside an actor who stands, against 1.8 mm/frame in real motion): held at
    every step, the network denoises around planted feet."""
    out = np.array(x, np.float64, copy=True)
    blend = round(cfg.blend_seconds * fps)
    for m in out:
        for hip, knee, ankle, below in legs:
            _, planted = _planted(m, ankle, below, level, cfg, fps)
            upper, lower = chain_lengths(m, hip, knee, ankle)
            # where a run holds the foot: where the clip so far left it, or its mean over the run
            spot_of = lambda a, b: m[known - 1, ankle] if a < known < b else m[a:b, ankle].mean(axis=0)  # noqa: E731
            for _ in range(2):   # a held foot the hip has left out of reach lifts (the spot moves with the run)
                for start, stop in _runs(planted):
                    spot = spot_of(start, stop)
                    held = np.broadcast_to(spot, (stop - start, 3)).copy()
                    held[:, UP] = m[start:stop, ankle, UP]
                    far = np.linalg.norm(held - m[start:stop, hip], axis=-1) > REACH * (upper + lower)
                    far[:max(known - start, 0)] = False
                    if far.any():
                        planted[start + int(np.argmax(far)):stop] = False
            if not planted[known:].any():
                continue
            target = m[:, ankle].copy()
            eases = _lock_eases(m, [ankle] + list(below), planted, blend, cfg.release_speed / fps)
            for (start, stop), (lo, hi, w) in zip(_runs(planted), _lock_weights(planted, blend, eases)):
                if stop <= known:
                    continue
                spot = spot_of(start, stop)
                target[lo:hi, FLOOR_PLANE] = ((1 - w[:, None]) * target[lo:hi][:, FLOOR_PLANE]
                                              + w[:, None] * spot[FLOOR_PLANE])
            held = np.flatnonzero(np.linalg.norm(target - m[:, ankle], axis=-1) > 1e-9)
            held = held[held >= known]
            before = m[held, ankle].copy()
            # the knee bends toward the toes (and a little toward the network's knee), as for the
            # cleanup's locked foot: the network's own bend plane flips where its leg is nearly
            # straight (the demo's knee jumped 235 mm in a frame)
            pole = _toe_pole(m, hip, knee, ankle, below, target, 0.0)[held]
            m[held, knee], m[held, ankle] = two_bone_ik(m[held, hip], m[held, knee], m[held, ankle], target[held],
                                                        upper, lower, pole)
            m[held[:, None], below] += (m[held, ankle] - before)[:, None]
    return out


@dataclass(frozen=True)
class HoldPlantedFeet:
    """A continued window's planted feet held still on the floor at every step (`hold_planted_feet`),
    contacts found by `cleanup`'s thresholds on the floor of the whole clip's actor, so the network
    denoises around planted feet instead of letting them creep."""

    cleanup: CleanupConfig
    name: str = "planted feet"

    def begin(self, run: RunContext) -> StepFix | None:
        """The hold of a continued window (None for fused windows)."""
        if run.continues is None:
            return None
        skel = run.skeleton
        floor = np.percentile(run.clip_actor[:, skel.indices(skel.feet), UP], self.cleanup.floor_percentile, axis=0)
        legs, level = body_leg_chains(skel), body_floor_levels(skel, floor)
        return lambda world, x0: hold_planted_feet(world, legs, level, run.continues, self.cleanup, run.fps)
