"""Reach timing: the reactor's hand meets a hand the actor offers, for as long as it is offered.

An actor's hand is offered when its wrist is held out toward the reactor (ahead of its shoulder,
along the floor-plane direction to the reactor's chest, by more than `OFFER_FRACTION` of the arm)
within the reactor's reach, and the other hand is not (two hands out hold a sword, push or hug),
while the two torsos stand more than `APART` apart (closer, a hand is not taken but tucked in). The offer is read from the actor and the reactor's torso only, so it
does not depend on where the network has put the reactor's arms. Offers shorter than
`MIN_OFFER_SECONDS` are a gesture passing by, not an offer; gaps shorter than that are bridged.

While a hand is offered the reactor's nearer hand (the network's own choice: the wrist nearer the
offered one over the offer) goes to it: its wrist to the far side of the actor's palm, so that the
palms meet, by two-bone arm IK (bones kept); the body steps over at the approach pace where the
hand is out of reach. The reach eases in over `LEAD_SECONDS` before the offer, so the hand goes
out as the actor's comes toward it, and out again over as long after it, so the arm comes back
after the release. Around a user's pin or key the reach gives way (`yielding_to`), and with
any pin or key the body does not step for it: the user's constraints win. `ReachTiming` runs this on the sampler's body estimate at every step.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig.solve import chain_lengths, segment_closest_points, steady_bend, two_bone_ik
from ..rig.tracks import FLOOR_PLANE
from ..skeleton import Skeleton
from .base import RunContext, StepFix
from .feet import _runs
from .reach import DOWN, arm_chains, hand_joints_by_wrist, reach_pins, step_toward_pins

OFFER_FRACTION = 0.5      # of the actor's arm length: how far ahead of its shoulder an offered wrist is held
REACH_MARGIN = 0.3        # m beyond the reactor's arm length an offered hand may be: a step closes it
APART = 0.55              # m between the torsos' centre lines: closer, a hand held out is not offered
MIN_OFFER_SECONDS = 0.3   # shorter offers are ignored, shorter gaps between offers bridged
LEAD_SECONDS = 0.5        # the reach eases in over this before an offer and out over this after it
YIELD_SECONDS = 1.0       # ... and gives way over this around a user's pin or key
BEND_SECONDS = 0.1        # the reaching elbow's bend plane turns over about this (a Gaussian sigma)
SOFT_REACH = 0.1          # of the arm: within this of full reach the arm straightens gradually (soft IK)


def palm_centres(motion: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(..., N, 2, 3) (left, right) palm centres of a full-skeleton motion (..., N, J, 3): halfway from
    the wrist to the mean of its hand's joints that hang directly off it (`_palm_base`)."""
    p = np.asarray(motion, np.float64)
    out = []
    for wrist_name, hand in ((skeleton.left_wrist, skeleton.hand_left), (skeleton.right_wrist, skeleton.hand_right)):
        wrist = skeleton.index(wrist_name)
        base = p[..., _palm_base(skeleton, wrist, skeleton.indices(list(hand))), :].mean(-2)
        out.append(0.5 * (p[..., wrist, :] + base))
    return np.stack(out, axis=-2)


def _palm_base(skeleton: Skeleton, wrist: int, hand: np.ndarray) -> list[int]:
    """The hand joints (of `hand`, full indices) that hang directly off `wrist` (the wrist itself if none)."""
    off = [int(j) for j in hand if skeleton.parents[int(j)] == wrist]
    return off or [wrist]


def offer_weights(actor: np.ndarray, reactor_body: np.ndarray, skeleton: Skeleton, fps: float) -> np.ndarray:
    """(N, 2) how much each (left, right) actor hand is offered to the reactor, 0-1: 1 on the frames of
    each offer (module docstring), eased to 0 over `LEAD_SECONDS` before and after it.

    actor (N, J, 3) full skeleton, reactor_body (N, J_B, 3) body joints, world model space."""
    a = np.asarray(actor, np.float64)
    r = np.asarray(reactor_body, np.float64)
    body = skeleton.body_names
    chest = r[:, [body.index(skeleton.left_arm[0]), body.index(skeleton.right_arm[0])]].mean(1)
    r_arms = arm_chains(skeleton, body_only=True)
    reach = max(sum(chain_lengths(r, s, e, w)) for s, e, w in r_arms)
    span = max(1, int(round(MIN_OFFER_SECONDS * fps)))
    lead = max(1, int(round(LEAD_SECONDS * fps)))
    hips, neck = body.index(skeleton.root), body.index("Neck")
    on_actor, on_reactor = segment_closest_points(a[:, skeleton.index(skeleton.root)], a[:, skeleton.index("Neck")],
                                                  r[:, hips], r[:, neck])
    apart = np.linalg.norm(on_actor - on_reactor, axis=-1) > APART
    out = np.zeros((len(a), 2))
    out_ahead = []
    for s, e, w in arm_chains(skeleton, body_only=False):
        arm = sum(chain_lengths(a, s, e, w))
        toward = (chest - a[:, s])[:, FLOOR_PLANE]
        toward /= np.maximum(np.linalg.norm(toward, axis=-1, keepdims=True), 1e-9)
        ahead = ((a[:, w] - a[:, s])[:, FLOOR_PLANE] * toward).sum(-1) > OFFER_FRACTION * arm
        near = np.linalg.norm((a[:, w] - chest)[:, FLOOR_PLANE], axis=-1) < reach + REACH_MARGIN
        out_ahead.append((ahead, near))
    for side, (ahead, near) in enumerate(out_ahead):
        # one hand held out: both out is a grip, a push or a hug, not a hand to take
        offered = ahead & near & apart & ~out_ahead[1 - side][0]
        for start, end in _runs(~offered):          # bridge short gaps between offers
            if 0 < start and end < len(a) and end - start < span:
                offered[start:end] = True
        for start, end in _runs(offered):           # drop passing gestures
            if end - start < span:
                offered[start:end] = False
        out[:, side] = eased_around(offered, lead)
    return out


def eased_around(frames: np.ndarray, lead: int) -> np.ndarray:
    """(N,) 1 on the True frames of `frames` (N,) bool, falling to 0 over `lead` frames on either side
    (a smoothstep of the distance to the nearest True frame)."""
    idx = np.flatnonzero(frames)
    if not len(idx):
        return np.zeros(len(frames))
    gap = np.abs(np.arange(len(frames))[:, None] - idx[None]).min(-1)
    u = np.clip(1.0 - gap / (lead + 1.0), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def yielding_to(weights: np.ndarray, constrained: np.ndarray, fps: float) -> np.ndarray:
    """(N, 2) offer weights that give way, eased over `YIELD_SECONDS`, around the frames a user's pin or
    key constrains (`constrained` (N,) bool): the user's constraint wins, and the arm has the time of a
    calm reach to go between the two."""
    if not constrained.any():
        return weights
    return weights * (1.0 - eased_around(constrained, max(1, int(round(YIELD_SECONDS * fps)))))[:, None]


def meet_offered_hands(x: np.ndarray, actor: np.ndarray, weights: np.ndarray, skeleton: Skeleton,
                       arms: list[tuple[int, int, int]], fps: float, speed: float | None,
                       carried: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """(N, J', 3) one reactor motion x with, for each actor hand offered (`weights` (N, 2)), the reactor's
    nearer wrist moved weight x the way to the far side of the actor's palm (palm on palm) by arm IK.

    arms: (shoulder, elbow, wrist) indices into x (`reach.arm_chains`); actor (N, J, 3) full skeleton;
    speed: m/s the body first steps toward a hand out of reach (None: the arm alone reaches);
    carried: wrist -> joints that move with it (the hand)."""
    a = np.asarray(actor, np.float64)
    a_wrists = a[:, skeleton.indices([skeleton.left_wrist, skeleton.right_wrist])]
    palms = palm_centres(a, skeleton)
    meet = 2.0 * palms - a_wrists          # (N, 2, 3) the reactor wrist's spot without its own hand: mirrored
    goals = []                                                            # (reactor wrist, frames, offer side)
    for side in range(2):
        for start, end in _runs(weights[:, side] > 0):
            # the reactor wrist nearer the offered hand over this offer: the network's choice
            gaps = [np.median(np.linalg.norm(x[start:end, w] - a_wrists[start:end, side], axis=-1)) for _, _, w in arms]
            goals.append((arms[int(np.argmin(gaps))][2], slice(start, end), side))
    if not goals:
        return x

    def blended(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mask, targets = np.zeros(m.shape[:2], bool), m.copy()
        for wrist, frames, side in goals:
            wgt = weights[frames, side, None]
            spot = meet[frames, side]
            hand = (carried or {}).get(wrist)
            if hand is not None and len(hand):   # the reactor's own palm onto the actor's
                own = 0.5 * (m[frames, wrist] + m[frames][:, _palm_base(skeleton, wrist, hand)].mean(1))
                spot = palms[frames, side] - (own - m[frames, wrist])
            targets[frames, wrist] = m[frames, wrist] + wgt * (spot - m[frames, wrist])
            mask[frames, wrist] = True
        return mask, targets

    if speed is not None:
        x = step_toward_pins(x, arms, *blended(x), fps, 0, None, speed)
    out = reach_pins(x, arms, *blended(x), 0, carried)
    # the IK's elbow (smoothed bend, median bone lengths) is not the model's even where the target is
    # the model's own wrist: bend direction and bone lengths go from the model's to the IK's with the
    # offer's weight, so the elbow cannot jump where an offer's easing begins or ends
    for wrist, frames, side in goals:
        shoulder, elbow = next((s, e) for s, e, w in arms if w == wrist)
        wgt = weights[frames, side]
        x_, o_ = x[frames], out[frames]

        def blend(a, b):
            return a + wgt * (b - a)
        upper = blend(np.linalg.norm(x_[:, elbow] - x_[:, shoulder], axis=-1),
                      np.linalg.norm(o_[:, elbow] - o_[:, shoulder], axis=-1))
        lower = blend(np.linalg.norm(x_[:, wrist] - x_[:, elbow], axis=-1),
                      np.linalg.norm(o_[:, wrist] - o_[:, elbow], axis=-1))
        bend = steady_bend(o_[:, shoulder], o_[:, wrist],
                           x_[:, elbow] + wgt[:, None] * (o_[:, elbow] - x_[:, elbow]) - o_[:, shoulder],
                           BEND_SECONDS * fps, DOWN)
        new_elbow, new_wrist = two_bone_ik(o_[:, shoulder], o_[:, elbow], o_[:, wrist], o_[:, wrist],
                                           upper, lower, pole=bend, soft=SOFT_REACH * float(np.median(upper + lower)))
        moved = new_wrist - o_[:, wrist]
        out[frames, elbow], out[frames, wrist] = new_elbow, new_wrist
        hand = (carried or {}).get(wrist)
        if hand is not None and len(hand):
            out[frames.start:frames.stop, hand] += moved[:, None]
    return out


@dataclass(frozen=True)
class ReachTiming:
    """The reactor's hand meets a hand the actor offers, for as long as it is offered, eased in before and
    out after (`offer_weights`, `meet_offered_hands`); the body steps over at `speed` m/s."""

    speed: float
    name: str = "reach timing"

    def begin(self, run: RunContext) -> StepFix | None:
        """The reach of one run (None for a skeleton without hands to offer)."""
        skeleton = run.skeleton
        if skeleton.left_wrist not in skeleton.body_names or skeleton.right_wrist not in skeleton.body_names:
            return None
        arms, constrained = arm_chains(skeleton, body_only=True), run.body_mask.any(-1)
        if run.continues:   # a continued window's known frames are the clip so far, reach included
            constrained[:run.continues] = False
        # with a user's pins or keys, they place the body: the arm alone reaches
        fps, speed, actor = run.fps, (None if constrained.any() else self.speed), run.actor

        def meet(world, x0):
            out = []
            for x in world:
                weights = yielding_to(offer_weights(actor, x, skeleton, fps), constrained, fps)
                out.append(meet_offered_hands(x, actor, weights, skeleton, arms, fps, speed) if weights.any() else x)
            return np.stack(out)
        return meet


def offered_hands_cleanup():
    """The pipeline's cleanup stage after the contact cleanup: each variation's hands the actor offers met
    again by the arm alone (`meet_offered_hands`, the hand carried with the wrist; giving way around the
    user's pins and keys, `yielding_to`),
    where smoothing, the floor and the feet have moved the body under them."""

    def stage(joints: np.ndarray, request, skeleton: Skeleton) -> np.ndarray:
        arms, carried = arm_chains(skeleton, body_only=False), hand_joints_by_wrist(skeleton)
        constrained = (np.zeros(len(request.actor), bool) if request.targets is None
                       else np.asarray(request.targets.mask, bool).any(-1))
        out = []
        for x in np.asarray(joints, np.float64):
            weights = yielding_to(offer_weights(request.actor, x[:, skeleton.body_indices], skeleton, request.fps),
                                  constrained, request.fps)
            out.append(meet_offered_hands(x, request.actor, weights, skeleton, arms, request.fps, None, carried)
                       if weights.any() else x)
        return np.stack(out)
    return stage
