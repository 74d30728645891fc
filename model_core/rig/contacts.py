"""Contact cleanup of a generated reactor (numpy): floor, planted feet, eased constraints.

`clean_reaction` runs after sampling, on world joint tracks (Y-up metres, any fps):
1. smooth: a light Gaussian low-pass of every joint track (sampler jitter; the hand joints
   about their wrist twice as wide), then every bone back to its median length over the clip,
   a left bone and its right mirror to the same length (parent first, directions kept);
2. ground: shift the reactor vertically (one offset for the clip) so its feet stand on the
   actor's floor (per-foot-joint levels estimated from the actor's feet), then bring down a
   body whose feet stay off the floor longer than a jump (`max_airborne_seconds`, eased);
3. feet: with `steps` (the default) the feet walk with the travelling body, a gait planned
   from the pelvis path (`gait`: one foot planted, the other swinging to where the body will
   be), the pelvis lowered where a planted foot is out of reach; without it, foot contacts
   are detected on the reactor (low and slow, with hysteresis) and each planted foot is
   locked at one spot on the floor, eased in and out over a few frames;
4. solve every frame's legs with analytic two-bone IK (hip fixed, knee bend direction kept,
   or toward the body's front for planned steps, the clip's median thigh/shin lengths), so
   feet reach their targets, no foot joint goes under the floor and stretched shins (e.g. on
   frame 0) get their length back;
5. put pins and keys back: their residual eased over `falloff` frames, exact on their frames;
   a pinned wrist is first reached by the arm (`reach`: the body steps toward a wrist pin it
   cannot reach before the feet are planned, then two-bone arm IK), so the arm keeps its bones.
"""
from __future__ import annotations

import numpy as np

from ..config import CleanupConfig
from ..skeleton import Skeleton
from .gait import HEEL_OFF_SOFT, REACH, FootKeys, FootPlan, heel_off, heel_roll_weight, plan_steps, reach_drop
from .reach import arm_chains, hand_joints_by_wrist, pin_drop_need, reach_pins, step_toward_pins
from .solve import bone_lengths, chain_lengths, ease_to_targets, two_bone_ik, with_bone_lengths
from .tracks import FLOOR_PLANE, UP, actor_pace_cap, smooth_tracks


def keep_bone_lengths(x: np.ndarray, parents: tuple[int, ...], mirror: np.ndarray | None = None) -> np.ndarray:
    """(N, J, 3) tracks with every bone at its median length, directions kept (parents first).

    mirror (J,): the joint on the other side (`Skeleton.mirror_permutation`); a bone and its
    mirror image then share the mean of their medians (a generated body's shins can differ
    by 7 cm, and a short leg cannot stand on the floor beside a long one)."""
    bones = np.array([(j, p) for j, p in enumerate(parents) if p >= 0], dtype=np.int64).reshape(-1, 2)
    median = np.zeros(len(parents))
    median[bones[:, 0]] = bone_lengths(x, bones)
    if mirror is not None:
        median = 0.5 * (median + median[np.asarray(mirror)])
    return with_bone_lengths(x, bones, median[bones[:, 0]])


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
    ease: sized from the gap at the release alone, a foot held while the model's slid on at
    65 mm/frame caught up at 145 mm/frame after the demo's key (docs/results.md, session 22)."""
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
    a frame (4.6 mm/frame beside an actor that stands and 1.8 mm/frame real, docs/results.md,
    session 22): held at every step, the network denoises around planted feet."""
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


def clean_reaction(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton, cfg: CleanupConfig,
                   fps: float, mask: np.ndarray | None = None, targets: np.ndarray | None = None,
                   falloff: int = 0, pace: tuple[float, float] | None = None) -> np.ndarray:
    """The cleaned reactor (..., N, J, 3) at `fps` (see the module docstring); the input is not changed.

    actor (N, J, 3) gives the floor; mask/targets (N, J)/(N, J, 3) are the pins and keys,
    met exactly after cleanup with their residual eased over `falloff` frames. pace (the
    sampler's actor_pace_factor, relocation_speed m/s): the body walks away from a released pin
    no faster than the sampler's root speed bound allows (`tracks.actor_pace_cap`).
    """
    reactor = np.asarray(reactor, np.float64)
    if not cfg.enabled:
        return reactor.copy()
    lead = reactor.shape[:-3]
    flat = reactor.reshape((-1,) + reactor.shape[-3:]).copy()
    feet = skeleton.indices(skeleton.feet)
    floor = np.percentile(np.asarray(actor, np.float64)[:, feet, UP], cfg.floor_percentile, axis=0)
    level = dict(zip(feet.tolist(), floor.tolist()))
    pinned = mask is not None and bool(mask.any())
    release = bound = None
    root = skeleton.index(skeleton.root)
    if pace is not None and pace[0] > 0:
        walk = np.asarray(actor, np.float64)[:, root][:, FLOOR_PLANE]
        keyed = (mask[:, root], np.asarray(targets, np.float64)[:, root][:, FLOOR_PLANE]) if pinned else (None, None)
        bound = actor_pace_cap(walk, pace[0], fps, pace[1] / fps, *keyed)
        release = (root, bound) if pinned else None
    arms = arm_chains(skeleton, body_only=False)
    legs = leg_chains(skeleton)
    for i in range(len(flat)):
        sigma = cfg.smooth_seconds * fps
        flat[i] = smooth_tracks(flat[i], sigma)
        if skeleton.num_hand:  # the hand stage's fingers flicker about the wrist: smooth them more
            hands, wrists = skeleton.hand_indices, skeleton.body_indices[skeleton.hand_wrist_in_body]
            rel = smooth_tracks(flat[i][:, hands] - flat[i][:, wrists], 2 * sigma)
            flat[i][:, hands] = flat[i][:, wrists] + rel
        if cfg.keep_bones:
            flat[i] = keep_bone_lengths(flat[i], skeleton.parents, skeleton.mirror_permutation)
        x = flat[i]
        if cfg.ground:   # first: a pin's reach depends on the shoulder's height
            own = np.percentile(x[:, feet, UP], cfg.floor_percentile, axis=0)
            x[..., UP] += float(np.median(floor - own))
            x[..., UP] -= sustained_lift(x[:, feet, UP] - floor, round(cfg.max_airborne_seconds * fps), sigma)[:, None]
        if pinned:   # before the feet: they step with the body
            x[:] = step_toward_pins(x, arms, mask, targets, fps, falloff, release)
        plans = [None] * len(legs)
        if cfg.lock_feet and cfg.steps and len(legs) == 2:   # the feet walk with the travelling body (rig/gait.py)
            plans = plan_steps(x, legs, level, fps, cfg.step_start_speed, cfg.step_adjust_distance,
                               cfg.step_height, _foot_keys(x, legs, mask, targets))
        if pinned or any(p is not None for p in plans):   # legs and low pins in reach: the body comes down
            low = pin_drop_need(x, arms, mask, targets, falloff) if pinned and cfg.ground else None
            speed = cfg.reach_drop_speed if bound is None else _drop_speed(x[:, root], bound, fps, cfg.reach_drop_speed)
            x[..., UP] -= reach_drop(x, legs, plans, fps, speed, low)[:, None]
        for (hip, knee, ankle, below), plan in zip(legs, plans):
            _solve_leg(x, hip, knee, ankle, below, level, cfg, fps, plan)
    if pinned:
        hands = hand_joints_by_wrist(skeleton)
        flat = np.stack([reach_pins(x, arms, mask, targets, falloff, hands) for x in flat])
        flat = ease_to_targets(flat, mask, targets, falloff)
    return flat.reshape(lead + flat.shape[-3:])


def _drop_speed(root: np.ndarray, bound: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """(N,) m/s the reach drop may change at onto each frame: `speed`, or what the root's own
    step (root (N, 3)) leaves of its pace bound (bound (N,) m/frame, `tracks.actor_pace_cap`),
    at least a quarter of `speed`: a reactor walking at the bound while its pelvis came up out
    of a drop stepped 18.0 mm/frame beside the demo actor against the 17.97 bound (session 21)."""
    step = np.diff(root, axis=0, prepend=root[:1])
    flat, rise = np.linalg.norm(step[:, FLOOR_PLANE], axis=-1), np.abs(step[:, UP])
    room = (np.sqrt(np.maximum(bound ** 2 - flat ** 2, 0.0)) - rise) * fps
    return np.clip(room, 0.25 * speed, speed)


def _foot_keys(x: np.ndarray, legs: list, mask: np.ndarray | None, targets: np.ndarray | None
               ) -> list[FootKeys] | None:
    """Per leg, the frames its ankle is keyed or pinned on and the keyed foot (for the gait)."""
    if mask is None or not mask.any():
        return None
    out = []
    for _, _, ankle, below in legs:
        feet = np.where(mask[:, below, None], targets[:, below], x[:, below])
        ankle_at = np.where(mask[:, ankle, None], targets[:, ankle], x[:, ankle])
        out.append(FootKeys(mask[:, ankle].copy(), ankle_at, feet - ankle_at[:, None]))
    return out


def sustained_lift(heights: np.ndarray, span: int, sigma: float) -> np.ndarray:
    """(N,) how far to lower each frame: the height the lowest foot joint (heights (N, F) above
    their floors) never comes under within +-span frames, so a body floating longer than a jump
    comes down while steps and short jumps are kept; smoothed so it eases in and out."""
    low = np.maximum(heights.min(axis=1), 0.0)
    if span < 1 or len(low) == 0:
        return np.zeros(len(low))
    padded = np.pad(low, span, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * span + 1)
    return smooth_tracks(windows.min(axis=1)[:, None, None], max(sigma, span / 2.0))[:, 0, 0]


def _solve_leg(x: np.ndarray, hip: int, knee: int, ankle: int, below: list[int], level: dict,
               cfg: CleanupConfig, fps: float, plan: FootPlan | None = None) -> None:
    """Lock (or follow the planned gait), ground and IK one leg of one motion x (N, J, 3) in place."""
    if plan is not None:
        target, offsets = plan.ankle.copy(), plan.offsets.copy()
    else:
        offsets = x[:, below] - x[:, ankle:ankle + 1]        # the foot below the ankle moves rigidly
        target = x[:, ankle].copy()
    if cfg.lock_feet and plan is None:
        heights, planted = _planted(x, ankle, below, level, cfg, fps)
        blend = round(cfg.blend_seconds * fps)
        eases = _lock_eases(x, [ankle] + list(below), planted, blend, cfg.release_speed / fps)
        for lo, hi, w in _lock_weights(planted, blend, eases):
            core = slice(lo + int(np.argmax(w >= 1.0)), hi - int(np.argmax(w[::-1] >= 1.0)))
            spot = x[core, ankle].mean(axis=0)
            # planted on the floor: the lowest foot joint at its floor level
            spot[UP] -= heights[core].mean()
            target[lo:hi] = (1 - w[:, None]) * target[lo:hi] + w[:, None] * spot
            held = offsets[core].mean(axis=0)                  # the toes stay put too
            offsets[lo:hi] = (1 - w[:, None, None]) * offsets[lo:hi] + w[:, None, None] * held
    if cfg.ground:  # no foot joint under its floor level
        low = np.stack([target[:, UP] + offsets[:, i, UP] - level[j] if j in level else np.full(len(x), np.inf)
                        for i, j in enumerate(below)] + [target[:, UP] - level[ankle]], -1).min(-1)
        target[:, UP] -= np.minimum(low, 0.0)
    upper, lower = chain_lengths(x, hip, knee, ankle)
    # the knee bends toward where the foot points (and a little toward the model's knee),
    # smoothed, as for a planned step: the model's own bend plane turns fast where its knee is
    # nearly straight, and the locked foot's IK flipped the knee with it (143 mm/frame two
    # frames after the demo's key, docs/results.md, session 21)
    pole = _toe_pole(x, hip, knee, ankle, below, target, 0.15 * fps)
    if plan is not None:
        # a planned step puts the foot where the model's knee did not expect it: bend toward the
        # body's front (and a little toward the model's own knee), never backwards; smoothed: the
        # model's knee direction can turn fast, and a turning bend plane swings the knee about a
        # planted foot
        pole = smooth_tracks((plan.knee_pole + 0.3 * _unit(x[:, knee] - x[:, hip]))[:, None], 0.15 * fps)[:, 0]
        # a foot behind the hip (planted, or just lifted off) may roll up off its toe
        behind = heel_roll_weight(x[:, hip], target, plan.knee_pole, upper + lower)
        target, offsets = heel_off(x[:, hip], target, offsets, REACH * (upper + lower), behind,
                                  HEEL_OFF_SOFT * (upper + lower))
    # soft IK for a locked foot too: where the eased body of a key pulls the hip away from it,
    # hard IK snapped the knee straight in a frame (101 mm/frame on the demo, 4 frames after a key)
    soft = (1 - REACH) * (upper + lower)
    x[:, knee], x[:, ankle] = two_bone_ik(x[:, hip], x[:, knee], x[:, ankle], target, upper, lower, pole, soft)
    x[:, below] = x[:, ankle:ankle + 1] + offsets


def contact_cleanup(cfg: CleanupConfig, falloff_seconds: float, pace: tuple[float, float] | None = None):
    """A ReactionPipeline cleanup stage running `clean_reaction` at the request's fps, with its
    pins/keys (and `pace`, the sampler's root speed bound for walking away from a pin)."""

    def stage(joints: np.ndarray, request, skeleton: Skeleton) -> np.ndarray:
        targets = request.targets
        mask = None if targets is None else np.asarray(targets.mask)
        positions = None if targets is None else np.asarray(targets.positions, np.float64)
        return clean_reaction(joints, request.actor, skeleton, cfg, request.fps, mask, positions,
                              int(round(falloff_seconds * request.fps)), pace)

    return stage
