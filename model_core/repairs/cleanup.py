"""Contact cleanup of a generated reactor (numpy): floor, planted feet, eased constraints.

`clean_reaction` runs after sampling, on world joint tracks (Y-up metres, any fps):
1. smooth: one-frame jumps spread over their neighbouring frames (`spike_ratio`), then a light
   Gaussian low-pass of what moves faster than `smooth_keep_hz` in every joint track (sampler
   jitter; the hand joints about their wrist twice as wide), elbows and wrists no faster than
   `arm_pace` x the actor's fastest joint (`rig.tracks.limb_at_most`), then every bone back to its median
   length over the clip, a left bone and its right mirror to the same length (parent first,
   directions kept, a shrunk bone's low-passed over time);
2. ground: shift the reactor vertically (one offset for the clip) so its feet stand on the
   actor's floor (per-foot-joint levels estimated from the actor's feet), then bring down a
   body whose feet stay off the floor longer than a jump (`max_airborne_seconds`, eased);
3. pelvis: the hips turned about the root so the pelvis's yaw stays within a few degrees of its
   heading (`pelvis.steady_pelvis`: a planted foot then points along it);
   feet: with `steps` (the default) the feet walk with the travelling body, a gait planned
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
from ..rig.solve import bone_lengths, chain_lengths, ease_to_targets, soft_limit, two_bone_ik, with_bone_lengths
from ..rig.tracks import (FLOOR_PLANE, UP, dilated, jitter_smoothed, largest_step, limb_at_most, root_at_most,
                          smooth_tracks, spikes_spread)
from ..skeleton import Skeleton
from .feet import _lock_eases, _lock_weights, _planted, _runs, _toe_pole, _unit, leg_chains
from .gait import HEEL_OFF_SOFT, REACH, FootKeys, FootPlan, heel_off, heel_roll_weight, plan_steps, reach_drop
from .pace import RootPace
from .pelvis import steady_pelvis
from .reach import arm_chains, hand_joints_by_wrist, pin_drop_need, reach_pins, step_toward_pins

# m/s an arm may always move at, however slow the actor (a gesture beside a still partner)
ARM_FLOOR_SPEED = 2.0
# s (a Gaussian sigma): a shrunk bone's direction is low-passed over this long (`keep_bone_lengths`)
BONE_EASE_SECONDS = 0.15
# a bone sampled this fraction (or more) shorter than its median follows its low-passed direction
SHRUNK_BONE = 0.1


def keep_bone_lengths(x: np.ndarray, parents: tuple[int, ...], mirror: np.ndarray | None = None,
                      sigma: float = 0.0) -> np.ndarray:
    """(N, J, 3) tracks with every bone at its median length, parents first.

    mirror (J,): the joint on the other side (`Skeleton.mirror_permutation`); a bone and its
    mirror image then share the mean of their medians (a generated body's shins can differ
    by 7 cm, and a short leg cannot stand on the floor beside a long one). sigma (frames): on
    the frames where the model shrinks a bone (a collarbone at 6 of its 14 cm) the bone gets its
    length back along its direction Gaussian low-passed over `sigma` (blended in over the first
    SHRUNK_BONE of shrinking): a shrunk bone's direction turns fast, and along it the restored
    child's swing grows with the length ratio (the running shoulder 102 mm/frame against its
    sampled 76); a bone at its length keeps its sampled direction; sigma 0: every bone along
    its sampled direction."""
    bones = np.array([(j, p) for j, p in enumerate(parents) if p >= 0], dtype=np.int64).reshape(-1, 2)
    median = np.zeros(len(parents))
    median[bones[:, 0]] = bone_lengths(x, bones)
    if mirror is not None:
        median = 0.5 * (median + median[np.asarray(mirror)])
    if sigma <= 0:
        return with_bone_lengths(x, bones, median[bones[:, 0]])
    out = np.array(x, np.float64, copy=True)
    for c, p in bones:
        d = x[:, c] - x[:, p]
        size = np.linalg.norm(d, axis=-1)
        # 0 where the sampled bone has its length, 1 where it is shrunk by SHRUNK_BONE or more
        short = np.clip((1.0 - size / max(median[c], 1e-9)) / SHRUNK_BONE, 0.0, 1.0)
        short = smooth_tracks(short[:, None, None], sigma)[:, 0, 0]
        aim = (1.0 - short[:, None]) * _unit(d) + short[:, None] * _unit(smooth_tracks(d[:, None], sigma)[:, 0])
        out[:, c] = out[:, p] + _unit(aim) * median[c]
    return out


def clean_reaction(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton, cfg: CleanupConfig,
                   fps: float, mask: np.ndarray | None = None, targets: np.ndarray | None = None,
                   falloff: int = 0, pace: RootPace | None = None,
                   trace: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """The cleaned reactor (..., N, J, 3) at `fps` (see the module docstring); the input is not changed.

    actor (N, J, 3) gives the floor; mask/targets (N, J)/(N, J, 3) are the pins and keys,
    met exactly after cleanup with their residual eased over `falloff` frames. pace: the body
    walks over to a pin at its approach speed and away from a released pin no faster than its
    actor cap allows (`RootPace.actor_cap`); None: at the default approach speed, uncapped.
    trace: a dict that gets the motion after each stage (`STAGES`, in order, each (..., N, J, 3);
    a stage that does not run leaves the motion as it was).
    """
    reactor = np.asarray(reactor, np.float64)
    if not cfg.enabled:
        return reactor.copy()
    lead = reactor.shape[:-3]
    flat = reactor.reshape((-1,) + reactor.shape[-3:]).copy()
    record = _recorder(trace, flat.shape, lead)
    feet = skeleton.indices(skeleton.feet)
    floor = np.percentile(np.asarray(actor, np.float64)[:, feet, UP], cfg.floor_percentile, axis=0)
    level = dict(zip(feet.tolist(), floor.tolist()))
    pinned = mask is not None and bool(mask.any())
    release = bound = None
    root = skeleton.index(skeleton.root)
    if pace is not None:
        walk = np.asarray(actor, np.float64)[:, root][:, FLOOR_PLANE]
        keyed = (mask[:, root], np.asarray(targets, np.float64)[:, root][:, FLOOR_PLANE]) if pinned else (None, None)
        bound = pace.actor_cap(walk, fps, *keyed)
        release = None if bound is None or not pinned else (root, bound)
    arms = arm_chains(skeleton, body_only=False)
    arm_cap = _arm_cap(actor, flat.shape[-3], arms, cfg.arm_pace, fps, mask, falloff)
    carried = hand_joints_by_wrist(skeleton) if skeleton.num_hand else {}
    legs = leg_chains(skeleton)
    left_first = skeleton.joint_names[legs[0][0]] == skeleton.left_hip if legs else True
    for i in range(len(flat)):
        sigma = cfg.smooth_seconds * fps
        flat[i] = spikes_spread(flat[i], cfg.spike_ratio, sigma)   # first: the keep-slow low-pass keeps a jump
        flat[i] = jitter_smoothed(flat[i], sigma, cfg.smooth_keep_hz, fps)
        if bound is not None:   # the jitter the smoothing keeps does not take the body past its pace bound
            flat[i] = root_at_most(flat[i][None], root, bound)[0]
        if arm_cap is not None:  # no arm whips faster than the actor moves (a network's fast swing)
            for shoulder, elbow, wrist in arms:
                flat[i] = limb_at_most(flat[i], shoulder, [elbow, wrist], arm_cap, carried)
        if skeleton.num_hand:  # the hand stage's fingers flicker about the wrist: smooth them more
            hands, wrists = skeleton.hand_indices, skeleton.body_indices[skeleton.hand_wrist_in_body]
            rel = jitter_smoothed(flat[i][:, hands] - flat[i][:, wrists], 2 * sigma, 0.5 * cfg.smooth_keep_hz, fps)
            flat[i][:, hands] = flat[i][:, wrists] + rel
        record("smooth", i, flat[i])
        if cfg.keep_bones:
            flat[i] = keep_bone_lengths(flat[i], skeleton.parents, skeleton.mirror_permutation, BONE_EASE_SECONDS * fps)
        record("bones", i, flat[i])
        if cfg.settle_seconds > 0 and cfg.settle_speed > 0:   # before the feet: they stand with it
            flat[i] = settled_beside_still_actor(flat[i], actor, root, fps, cfg.settle_speed, cfg.settle_seconds)
        record("settle", i, flat[i])
        x = flat[i]
        if cfg.ground:   # first: a pin's reach depends on the shoulder's height
            own = np.percentile(x[:, feet, UP], cfg.floor_percentile, axis=0)
            x[..., UP] += float(np.median(floor - own))
            x[..., UP] -= sustained_lift(x[:, feet, UP] - floor, round(cfg.max_airborne_seconds * fps), sigma)[:, None]
        record("ground", i, x)
        x[:] = steady_pelvis(x, skeleton, fps)
        record("pelvis", i, x)
        if pinned:   # before the feet: they step with the body
            x[:] = step_toward_pins(x, arms, mask, targets, fps, falloff, release,
                                    RootPace().approach if pace is None else pace.approach)
        record("step to pins", i, x)
        plans = [None] * len(legs)
        if cfg.lock_feet and cfg.steps and len(legs) == 2:   # the feet walk with the travelling body (gait.py)
            plans = plan_steps(x, legs, level, fps, cfg.step_start_speed, cfg.step_adjust_distance,
                               cfg.step_height, _foot_keys(x, legs, mask, targets), left_first)
        if trace is not None:   # the feet where the gait puts them (legs not yet solved)
            aimed = x.copy()
            for (_, _, ankle, below), plan in zip(legs, plans):
                if plan is not None:
                    aimed[:, ankle], aimed[:, below] = plan.ankle, plan.ankle[:, None] + plan.offsets
            record("gait", i, aimed)
        if pinned or any(p is not None for p in plans):   # legs and low pins in reach: the body comes down
            low = pin_drop_need(x, arms, mask, targets, falloff) if pinned and cfg.ground else None
            speed = cfg.reach_drop_speed if bound is None else _drop_speed(x[:, root], bound, fps, cfg.reach_drop_speed)
            x[..., UP] -= reach_drop(x, legs, plans, fps, speed, low)[:, None]
        record("reach drop", i, x)
        for (hip, knee, ankle, below), plan in zip(legs, plans):
            _solve_leg(x, hip, knee, ankle, below, level, cfg, fps, plan)
        record("legs", i, x)
    if pinned:
        hands = hand_joints_by_wrist(skeleton)
        flat = np.stack([reach_pins(x, arms, mask, targets, falloff, hands) for x in flat])
    for i in range(len(flat)):
        record("arm reach", i, flat[i])
    if pinned:
        flat = ease_to_targets(flat, mask, targets, falloff)
    for i in range(len(flat)):
        record("pins", i, flat[i])
    return flat.reshape(lead + flat.shape[-3:])


def _arm_cap(actor: np.ndarray, frames: int, arms: list[tuple[int, int, int]], ratio: float, fps: float,
             mask: np.ndarray | None, falloff: int) -> np.ndarray | None:
    """(frames,) m/frame an elbow or wrist may move onto each frame: `ratio` x the actor's fastest one-frame
    joint step over the clip, at least ARM_FLOOR_SPEED; unbounded within `falloff` frames of a pinned or
    keyed arm joint (the pins stage meets them); None with ratio 0."""
    if ratio <= 0:
        return None
    cap = np.full(frames, max(ratio * largest_step(actor), ARM_FLOOR_SPEED / fps))
    if mask is not None:
        held = np.asarray(mask, bool)[:, [j for arm in arms for j in arm[1:]]].any(-1)
        cap[dilated(held, max(falloff, 1))] = np.inf
    return cap


# the stages of `clean_reaction`, in order, as its `trace` names them
# ("gait": the feet where the planned steps put them, knees not yet solved; the motion goes on
# from "step to pins")
STAGES = ("smooth", "bones", "settle", "ground", "pelvis", "step to pins", "gait", "reach drop", "legs", "arm reach", "pins")


def _recorder(trace: dict[str, np.ndarray] | None, shape: tuple[int, ...], lead: tuple[int, ...]):
    """record(stage, i, x): motion i's tracks x (N, J, 3) after `stage` into `trace` (None: nothing)."""
    def record(stage: str, i: int, x: np.ndarray) -> None:
        if trace is not None:
            if stage not in trace:
                trace[stage] = np.zeros(lead + shape[1:])
            trace[stage].reshape(shape)[i] = x
    return record


def settled_beside_still_actor(x: np.ndarray, actor: np.ndarray, root: int, fps: float, speed: float,
                               seconds: float) -> np.ndarray:
    """One motion x (N, J, 3) whose root track is low-passed over `seconds` (a Gaussian sigma), all
    joints moved with it, on the frames where the actor's root moves slower than `speed` m/s (over
    half a second; blended in from twice that speed): beside someone standing, a person stands too,
    shifting weight now and then, instead of rocking on the spot. An actor clip of other frames
    (the floor's source only) settles nothing."""
    walk = np.asarray(actor, np.float64)[:, root]
    if len(walk) != len(x):   # an actor clip of other frames only gives the floor
        return x
    pace = np.linalg.norm(np.gradient(smooth_tracks(walk[:, None], 0.25 * fps)[:, 0], axis=0), axis=-1) * fps
    still = np.clip((2.0 * speed - pace) / speed, 0.0, 1.0)
    still = smooth_tracks(still[:, None, None], 0.25 * fps)[:, 0, 0]
    if not still.any():
        return x
    track = x[:, root]
    calm = smooth_tracks(track[:, None], seconds * fps)[:, 0]
    return x + (still[:, None] * (calm - track))[:, None]


def _drop_speed(root: np.ndarray, bound: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """(N,) m/s the reach drop may change at onto each frame: `speed`, or what the root's own
    step (root (N, 3)) leaves of its pace bound (bound (N,) m/frame, `tracks.actor_pace_cap`),
    at least a quarter of `speed`: a reactor walking at the bound while its pelvis comes up out
    of a drop would otherwise step past the bound."""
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
    # nearly straight, and the locked foot's IK would flip the knee with it
    pole = _toe_pole(x, hip, knee, ankle, below, target, 0.15 * fps)
    if plan is not None:
        # a planned step puts the foot where the model's knee did not expect it: the knee bends
        # toward where the planned foot points and the pelvis faces (never backwards, whatever
        # the model's own knee or toes did: a bend plane taken from them turned half a circle in a
        # swing and swung the knee 390 mm in a frame), smoothed over PLANNED_POLE_SECONDS
        toward = plan.offsets[:, 0] * [1.0, 0.0, 1.0] if plan.offsets.shape[1] else plan.knee_pole
        pole = smooth_tracks((0.5 * _unit(toward) + plan.knee_pole)[:, None], PLANNED_POLE_SECONDS * fps)[:, 0]
        # a foot behind the hip (planted, or just lifted off) may roll up off its toe
        behind = heel_roll_weight(x[:, hip], target, plan.knee_pole, upper + lower)
        target, offsets = heel_off(x[:, hip], target, offsets, REACH * (upper + lower), behind,
                                  HEEL_OFF_SOFT * (upper + lower))
    # soft IK for a locked foot too: where the eased body of a key pulls the hip away from it,
    # hard IK snapped the knee straight in a frame (101 mm/frame on the demo, 4 frames after a key)
    soft = (1 - REACH) * (upper + lower)
    if plan is not None:   # a swinging foot's last straightening eased; a planted one stays put
        target = _eased_extension(x[:, hip], target, upper + lower, soft, KNEE_EASE_SECONDS * fps, ~plan.planted)
    x[:, knee], x[:, ankle] = two_bone_ik(x[:, hip], x[:, knee], x[:, ankle], target, upper, lower, pole,
                                          0.0 if plan is not None else soft)
    x[:, below] = x[:, ankle:ankle + 1] + offsets


# s (a Gaussian sigma): a planned step's knee bend direction is low-passed over this long (over
# 0.25 s it turned a quarter circle within a running swing: the knee 134 mm/frame, its foot 130)
PLANNED_POLE_SECONDS = 0.4
# s (a Gaussian sigma): a leg's extension is low-passed over this long where it comes up to full
# reach (`_eased_extension`)
KNEE_EASE_SECONDS = 0.05


def _eased_extension(hip: np.ndarray, target: np.ndarray, reach: float, soft: float, sigma: float,
                     swinging: np.ndarray) -> np.ndarray:
    """IK targets (N, 3) for a leg of `reach` from hips (N, 3): `target` brought within reach
    (`soft_limit`, soft IK) and, on the `swinging` frames (N,) where the leg comes up to full reach,
    no farther from the hip than its distance Gaussian low-passed over `sigma` frames: a swing ending
    beyond reach straightened the knee within the last frame (the walking knee 132 mm/frame where
    its planned foot moved 124)."""
    d = target - hip
    dist = np.linalg.norm(d, axis=-1)
    limited = soft_limit(dist, reach, soft)
    eased = np.minimum(limited, smooth_tracks(limited[:, None, None], sigma)[:, 0, 0])
    near = np.clip((limited - (reach - 4.0 * soft)) / (2.0 * soft), 0.0, 1.0) * swinging   # 1 within 2 soft of reach
    length = limited + near * (eased - limited)
    return hip + d * (length / np.maximum(dist, 1e-9))[:, None]


def contact_cleanup(cfg: CleanupConfig, falloff_seconds: float, pace: RootPace | None = None):
    """A ReactionPipeline cleanup stage running `clean_reaction` at the request's fps, with its
    pins/keys and the sampler's root pace (walking over to and away from a pin); stage(..., trace=dict)
    also gets the motion after each of its stages (`clean_reaction`'s trace)."""

    def stage(joints: np.ndarray, request, skeleton: Skeleton, trace: dict | None = None) -> np.ndarray:
        targets = request.targets
        mask = None if targets is None else np.asarray(targets.mask)
        positions = None if targets is None else np.asarray(targets.positions, np.float64)
        return clean_reaction(joints, request.actor, skeleton, cfg, request.fps, mask, positions,
                              int(round(falloff_seconds * request.fps)), pace, trace)

    return stage
