"""Interaction quality beside real motion: does the reactor respect the other body, its own travel
direction and the actor's timing?

Each metric is a small function on world joints (F, J, 3): Y up, metres, the skeleton's joint
order, at `fps`. `interaction_report` generates reactors with the product's pipeline
(`settings.make_pipeline` at the add-on's defaults, one pipeline per seed) for held-out actors
and prints each metric beside the real motion's own value: the CMU pair's real reactor (`b.bvh`)
where there is a real partner, otherwise the actor's own motion (a walker's backwards share, toe
yaw, wrist step, acceleration and floor are what real motion of that kind does).

Held-out actors (`held_out_clips`): whole trials of `../shared/data/cmu_single` that the
starter's recipe holds out (a walk, a brisk walk, a run, a dance, a swordplay take), a still
actor (one standing pose of a held-out trial, held), the CMU pair (with its real reactor), each
also mirrored left-right (`mirror`) and turned about Y (`turn`), and the procedural demo actor
(`choreography.handshake_actor`, for the hand distance while its hand is out).

`python -m model_core interaction [--seconds S] [--seeds 0 1]` prints the table.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..config import CleanupConfig
from ..repairs.feet import detect_contacts, leg_chains
from ..motion.dataset import mirror_positions
from ..repairs.travel import facing_yaw
from ..rig.tracks import largest_step
from ..rig.solve import segment_closest_points
from ..rotations import axis_rotation
from ..skeleton import Skeleton
from .cmu_take import CMU_TAKE

UP = 1
FLOOR = [0, 2]
REPO = Path(__file__).resolve().parents[2]
SOLO_ROOT = REPO.parent / "shared" / "data" / "cmu_single"

TORSO_RADIUS = 0.12      # m: radius of the Hips-Neck torso capsule (half a torso's depth, about)
FAST_SPEED = 0.7         # m/s of the root on the floor plane: above it a step counts as travel
IDLE_SECONDS = 5.0       # the idle root speed is measured over the clip's last this long
HAND_OUT_FRACTION = 0.6  # of the arm's length the wrist is ahead of its shoulder when the hand is out
TURN_DEGREES = 90.0      # the turned variant's yaw

# held-out trials of the starter's recipe (`solo_holdout`), by kind: (label, trial key)
HELD_OUT = (("walk", "2_2"), ("brisk walk", "7_12"), ("run", "2_3"), ("dance", "5_11"), ("sword", "2_8"))
STILL_FROM = "2_8"       # the still actor holds the stillest two-feet-down pose of this trial


# ---- geometry ----------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def pelvis_facing(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(..., F, 3) unit floor-plane forward of the pelvis (`repairs.travel.facing_yaw`, the direction the
    forward-travel repair turns the reactor to)."""
    yaw = facing_yaw(np.asarray(positions, np.float64), skeleton, body=False)
    return np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(...,) the shortest distance (m) between segments p1-q1 and p2-q2, all (..., 3), per row."""
    on_first, on_second = segment_closest_points(p1, q1, p2, q2)
    return np.linalg.norm(on_first - on_second, axis=-1)


def floor_speed(track: np.ndarray, fps: float) -> np.ndarray:
    """(..., F) floor-plane speed (m/s) of a joint track (..., F, 3): central differences, one-sided at the ends."""
    v = np.gradient(np.asarray(track, np.float64)[..., FLOOR], axis=-2) * fps
    return np.linalg.norm(v, axis=-1)


# ---- the metrics -------------------------------------------------------------------------------
def torso_clearance(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton,
                    radius: float = TORSO_RADIUS) -> float:
    """Torso clearance (m): min over frames of the distance between the two bodies' Hips-Neck segments
    minus 2 x `radius` (the gap between two torso capsules of that radius); below 0 the torsos overlap,
    -2 x radius where the segments cross (walked through)."""
    hips, neck = skeleton.index(skeleton.root), skeleton.index("Neck")
    r, a = np.asarray(reactor, np.float64), np.asarray(actor, np.float64)
    d = segment_distance(r[:, hips], r[:, neck], a[:, hips], a[:, neck])
    return float(d.min() - 2.0 * radius)


def backwards_share(motion: np.ndarray, skeleton: Skeleton, fps: float, speed: float = FAST_SPEED) -> float:
    """Backwards share when fast (0-1): of the frames whose root floor-plane speed exceeds `speed` m/s,
    the share whose floor-plane velocity points more than 90 degrees from the pelvis facing
    (`pelvis_facing`); NaN when no frame is that fast."""
    p = np.asarray(motion, np.float64)
    root = p[:, skeleton.index(skeleton.root)]
    v = np.gradient(root, axis=0) * fps
    v[:, UP] = 0.0
    fast = np.linalg.norm(v, axis=-1) > speed
    if not fast.any():
        return float("nan")
    along = (v * pelvis_facing(p, skeleton)).sum(-1)
    return float((along[fast] < 0).mean())


def foot_floor_levels(actor: np.ndarray, skeleton: Skeleton, percentile: float | None = None) -> np.ndarray:
    """(len(skeleton.feet),) each foot joint's floor height (m): a low percentile of its heights in
    `actor` (as the cleanup takes the actor's floor, `metrics.floor_height`)."""
    from .metrics import floor_height

    pct = CleanupConfig().floor_percentile if percentile is None else percentile
    return floor_height(np.asarray(actor, np.float64)[:, skeleton.indices(skeleton.feet)], percentile=pct)


def planted_frames(motion: np.ndarray, skeleton: Skeleton, fps: float, levels: np.ndarray | None = None,
                   cfg: CleanupConfig | None = None) -> list[tuple[int, int, np.ndarray]]:
    """Per leg: (ankle, first joint below the ankle, planted (F,)) by the cleanup's contact rule
    (`repairs.feet.detect_contacts`: the foot's lowest joint within the contact height of its floor
    level and the ankle slow on the floor plane); levels (len(feet),) default to the motion's own."""
    p = np.asarray(motion, np.float64)
    cfg = cfg or CleanupConfig()
    levels = foot_floor_levels(p, skeleton) if levels is None else np.asarray(levels, np.float64)
    level = {int(j): float(h) for j, h in zip(skeleton.indices(skeleton.feet), levels)}
    out = []
    for _hip, _knee, ankle, below in leg_chains(skeleton):
        joints = [ankle] + [b for b in below if b in level]
        heights = np.stack([p[:, j, UP] - level.get(j, level[ankle]) for j in joints], -1).min(-1)
        speed = floor_speed(p[:, ankle], fps)
        toe = below[0] if below else -1
        out.append((ankle, toe, detect_contacts(heights, speed, cfg, fps)))
    return out


def toe_pelvis_yaw(motion: np.ndarray, skeleton: Skeleton, fps: float, levels: np.ndarray | None = None) -> float:
    """Toe vs pelvis yaw (degrees, 0-180): the median over planted (frame, foot) pairs (`planted_frames`)
    of the floor-plane angle between the ankle->toe direction and the pelvis facing; NaN when no
    foot is planted (or the skeleton has no toe joints)."""
    p = np.asarray(motion, np.float64)
    facing = pelvis_facing(p, skeleton)
    angles = []
    for ankle, toe, planted in planted_frames(p, skeleton, fps, levels):
        if toe < 0 or not planted.any():
            continue
        foot = p[planted, toe] - p[planted, ankle]
        foot[:, UP] = 0.0
        foot = _unit(foot)
        cos = np.clip((foot * facing[planted]).sum(-1), -1.0, 1.0)
        angles.append(np.degrees(np.arccos(cos)))
    if not angles:
        return float("nan")
    return float(np.median(np.concatenate(angles)))


def wrist_step(motion: np.ndarray, skeleton: Skeleton) -> float:
    """Largest one-frame wrist step (m/frame at the motion's fps), over both wrists."""
    return largest_step(motion, skeleton.indices([skeleton.left_wrist, skeleton.right_wrist]))


def wrist_step_ratio(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> float:
    """The reactor's largest one-frame wrist step over the actor's largest one-frame joint step (same fps);
    NaN beside an actor who never moves a joint 1 mm in a frame (a held pose)."""
    limit = largest_step(actor)
    return wrist_step(reactor, skeleton) / limit if limit > 1e-3 else float("nan")


def actor_floor(actor: np.ndarray, skeleton: Skeleton, percentile: float | None = None) -> float:
    """The actor's floor (m): a low percentile (the cleanup's `floor_percentile`) of its lowest foot
    joint's height per frame."""
    pct = CleanupConfig().floor_percentile if percentile is None else percentile
    low = np.asarray(actor, np.float64)[:, skeleton.indices(skeleton.feet), UP].min(-1)
    return float(np.percentile(low, pct))


def lowest_foot(motion: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> float:
    """Floor (m): the median over frames of the motion's lowest foot joint height, relative to the
    actor's floor (`actor_floor`); the actor itself scores a few cm (its ankles and toes sit above the
    sole), a floating body more, a sunken one less than 0."""
    low = np.asarray(motion, np.float64)[:, skeleton.indices(skeleton.feet), UP].min(-1)
    return float(np.median(low) - actor_floor(actor, skeleton))


def idle_root_speed(motion: np.ndarray, skeleton: Skeleton, fps: float, seconds: float = IDLE_SECONDS) -> float:
    """Idle root speed (m/s): the median 3-D speed of the root over the clip's last `seconds` (the
    whole clip when shorter), from central differences."""
    root = np.asarray(motion, np.float64)[:, skeleton.index(skeleton.root)]
    speed = np.linalg.norm(np.gradient(root, axis=0), axis=-1) * fps
    return float(np.median(speed[-max(2, int(round(seconds * fps))):]))


def mean_acceleration(motion: np.ndarray) -> float:
    """Mean joint acceleration (mm/frame² at the motion's fps): mean |p[n+1] - 2p[n] + p[n-1]| over
    frames and joints (`metrics.mean_acceleration`); compare motions at the same fps (30)."""
    from .metrics import mean_acceleration as _mean_acceleration

    return _mean_acceleration(np.asarray(motion, np.float64))


def hand_out(actor: np.ndarray, skeleton: Skeleton, fraction: float = HAND_OUT_FRACTION) -> np.ndarray:
    """(F, 2) whether the actor's (left, right) hand is out: its wrist lies ahead of its shoulder, along
    the pelvis facing, by more than `fraction` of the arm's length (upper arm + forearm, medians)."""
    p = np.asarray(actor, np.float64)
    facing = pelvis_facing(p, skeleton)
    out = []
    for arm in (skeleton.left_arm, skeleton.right_arm):
        shoulder, elbow, wrist = skeleton.indices(arm[-3:])
        length = (np.median(np.linalg.norm(p[:, elbow] - p[:, shoulder], axis=-1))
                  + np.median(np.linalg.norm(p[:, wrist] - p[:, elbow], axis=-1)))
        ahead = ((p[:, wrist] - p[:, shoulder]) * facing).sum(-1)
        out.append(ahead > fraction * length)
    return np.stack(out, axis=-1)


def hand_distance_out(reactor: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> float:
    """Hand distance while the actor's hand is out (m): the median over the frames where an actor hand
    is out (`hand_out`) of the distance from that hand's palm centre to the reactor's nearest palm
    centre (`repairs.timing.palm_centres`: palms that touch score a few cm, wrists of a handshake sit
    about a hand apart); NaN when the actor's hand is never out."""
    from ..repairs.timing import palm_centres

    r, a = np.asarray(reactor, np.float64), np.asarray(actor, np.float64)
    out = hand_out(a, skeleton)
    if not out.any():
        return float("nan")
    gaps = np.linalg.norm(palm_centres(a, skeleton)[:, :, None] - palm_centres(r, skeleton)[:, None], axis=-1).min(-1)
    return float(np.median(gaps[out]))


# ---- actors ------------------------------------------------------------------------------------
def mirror(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """The clip mirrored left-right (`motion.dataset.mirror_positions`: x negated, sides swapped), a
    valid body on the same skeleton."""
    return mirror_positions(np.asarray(positions, np.float64), skeleton)


def turn(positions: np.ndarray, degrees: float, pivot: np.ndarray | None = None) -> np.ndarray:
    """The clip turned by `degrees` about the vertical axis through `pivot` (default: frame 0's first
    joint on the floor plane); a positive angle turns +Z toward +X."""
    p = np.asarray(positions, np.float64)
    pivot = np.array(p.reshape(-1, p.shape[-2], 3)[0, 0] if pivot is None else pivot, np.float64)
    pivot[UP] = 0.0
    return (p - pivot) @ axis_rotation("Y", degrees).T + pivot


@dataclass(frozen=True)
class Clip:
    """One actor at `fps` (world, Y-up metres), its real partner if it has one, and whether it is still."""

    name: str
    actor: np.ndarray
    fps: float
    partner: np.ndarray | None = None
    still: bool = False
    procedural: bool = False   # a made-up actor: its own motion is no real reference


def still_pose(motion: np.ndarray, skeleton: Skeleton, fps: float) -> int:
    """The frame of the motion that is stillest (mean joint speed) among those with both feet planted
    (the cleanup's contact rule); the stillest frame overall when no frame has both down."""
    p = np.asarray(motion, np.float64)
    speed = np.linalg.norm(np.gradient(p, axis=0), axis=-1).mean(-1) * fps
    both = np.logical_and.reduce([planted for _, _, planted in planted_frames(p, skeleton, fps)])
    return int(np.argmin(np.where(both, speed, np.inf))) if both.any() else int(np.argmin(speed))


def variants(clip: Clip, skeleton: Skeleton, degrees: float = TURN_DEGREES) -> list[Clip]:
    """The clip, mirrored left-right and turned about Y (the partner, if any, transformed alike)."""
    pivot = clip.actor[0, skeleton.index(skeleton.root)]
    both = lambda f: (f(clip.actor), None if clip.partner is None else f(clip.partner))  # noqa: E731
    out = [clip]
    for tag, fn in (("mirrored", lambda x: mirror(x, skeleton)),
                    (f"turned {degrees:g}°", lambda x: turn(x, degrees, pivot))):
        actor, partner = both(fn)
        out.append(dataclasses.replace(clip, name=f"{clip.name}, {tag}", actor=actor, partner=partner))
    return out


def held_out_clips(skeleton: Skeleton, fps: float, seconds: float = 6.0, solo_root: str | Path = SOLO_ROOT,
                   take: str | Path = CMU_TAKE, trials: tuple[tuple[str, str], ...] = HELD_OUT,
                   still_from: str | None = STILL_FROM, with_variants: bool = True, demo: bool = True) -> list[Clip]:
    """The held-out actors at `fps`, each cut to `seconds`: the `trials` (label, trial key) of the
    single-person data, a still actor (`still_pose` of `still_from` held for `seconds`), the CMU pair
    with its real reactor, each mirrored and turned too (`variants`), and the procedural demo actor."""
    from ..motion.resample import resample
    from ..motion.single import load_solo_takes, trial_key

    frames = int(round(seconds * fps))
    takes = {trial_key(t.name): t for t in load_solo_takes(solo_root, skeleton)}
    base = []
    for label, key in trials:
        if key not in takes:
            raise FileNotFoundError(f"held-out trial {key} not found under {solo_root}")
        t = takes[key]
        base.append(Clip(f"{label} {t.name}", resample(np.asarray(t.positions), t.fps, fps)[:frames], fps))
    if still_from is not None and still_from in takes:
        t = takes[still_from]
        motion = resample(np.asarray(t.positions), t.fps, fps)
        f = still_pose(motion, skeleton, fps)
        base.append(Clip(f"still ({t.name} frame {f} held)", np.repeat(motion[f:f + 1], max(frames, 3), 0), fps,
                         still=True))
    if (Path(take) / "a.bvh").exists():
        from .cmu_take import cmu_pair

        actor, partner = cmu_pair(skeleton, fps, Path(take))
        base.append(Clip("CMU pair a.bvh", actor[:frames], fps, partner=partner[:frames]))
    clips = [v for c in base for v in (variants(c, skeleton) if with_variants else [c])]
    if demo:
        from ..choreography import handshake_actor

        clips.append(Clip("demo actor", handshake_actor(fps=fps, seconds=max(seconds, 6.0))[0], fps, procedural=True))
    return clips


# ---- the report --------------------------------------------------------------------------------
COLUMNS = (  # (key, heading, format)
    ("clearance", "torso clearance (m)", "{:.2f}"),
    ("backwards", "backwards when fast", "{:.0%}"),
    ("toe_yaw", "toe vs pelvis yaw (°)", "{:.0f}"),
    ("wrist_step", "wrist step max (mm/frame)", "{:.0f}"),
    ("wrist_ratio", "wrist step / actor's joint step", "{:.2f}"),
    ("floor_raw", "lowest foot raw (cm)", "{:+.1f}"),
    ("floor", "lowest foot (cm)", "{:+.1f}"),
    ("idle_speed", "idle root speed (m/s)", "{:.2f}"),
    ("acceleration", "mean accel (mm/frame²)", "{:.2f}"),
    ("accel_ratio", "accel / real", "{:.2f}"),
    ("hand_out", "hand distance, actor's hand out (m)", "{:.2f}"),
)


def motion_metrics(motion: np.ndarray, clip: Clip, skeleton: Skeleton, raw: np.ndarray | None = None,
                   real: dict | None = None) -> dict:
    """Every metric of one motion (F, J, 3) beside `clip.actor` at `clip.fps`: the partner metrics
    (clearance, hand distance) against the actor, the floor against the actor's floor; raw (F, J, 3)
    the same sample before the cleanup; real (the real motion's metrics) for the ratios."""
    actor, fps = clip.actor, clip.fps
    levels = foot_floor_levels(actor, skeleton)
    out = {
        "clearance": torso_clearance(motion, actor, skeleton) if motion is not actor else float("nan"),
        "backwards": backwards_share(motion, skeleton, fps),
        "toe_yaw": toe_pelvis_yaw(motion, skeleton, fps, levels),
        "wrist_step": 1000.0 * wrist_step(motion, skeleton),
        "wrist_ratio": wrist_step_ratio(motion, actor, skeleton),
        "floor_raw": 100.0 * lowest_foot(raw, actor, skeleton) if raw is not None else float("nan"),
        "floor": 100.0 * lowest_foot(motion, actor, skeleton),
        "idle_speed": idle_root_speed(motion, skeleton, fps) if clip.still else float("nan"),
        "acceleration": mean_acceleration(motion),
        "hand_out": hand_distance_out(motion, actor, skeleton) if motion is not actor else float("nan"),
    }
    ref = (real or {}).get("acceleration", float("nan"))
    out["accel_ratio"] = out["acceleration"] / ref if np.isfinite(ref) and ref > 0 else float("nan")
    return out


@dataclass(frozen=True)
class Row:
    """One table row: the clip, whose motion ('real: ...' or 'seed N') and its metrics."""

    clip: str
    motion: str
    metrics: dict


def interaction_report(model, actors: list[Clip], seeds: tuple[int, ...] = (0, 1), settings=None,
                       file: TextIO | None = sys.stdout) -> list[Row]:
    """Generate a reactor per actor and seed with the product's pipeline (`make_pipeline(model,
    GenerationSettings(seed=s))`, or `settings` with each seed), score it and its raw sample (the same
    run before the cleanup) beside the real motion, and print the table to `file` (None: not)."""
    from ..pipeline import ReactionRequest
    from ..settings import GenerationSettings, make_pipeline

    skeleton = model.skeleton
    settings = settings or GenerationSettings()
    rows: list[Row] = []
    for clip in actors:
        if abs(clip.fps - float(model.fps)) > 1e-6:
            raise ValueError(f"{clip.name}: the report runs at the model's {model.fps:g} fps, "
                             f"the clip is at {clip.fps:g}")
        if clip.partner is not None:
            real = motion_metrics(clip.partner, clip, skeleton, raw=clip.partner)
            label = "real partner"
        else:
            real = motion_metrics(clip.actor, clip, skeleton, raw=clip.actor)
            label = "the actor (procedural)" if clip.procedural else "real (the actor)"
        real["accel_ratio"] = 1.0
        rows.append(Row(clip.name, label, real))
        for seed in seeds:
            pipe = make_pipeline(model, dataclasses.replace(settings, seed=int(seed)))
            request = ReactionRequest(np.asarray(clip.actor, np.float64), float(clip.fps))
            run = pipe.run(request)
            cleaned = run.run_to_end()[0]
            raw = pipe.raw(run.sampling.result, request)[0]
            rows.append(Row(clip.name, f"seed {seed}", motion_metrics(cleaned, clip, skeleton, raw, real)))
        if file is not None:
            print(f"  {clip.name}: done", file=sys.stderr, flush=True)
    if file is not None:
        print(markdown(rows), file=file, flush=True)
    return rows


def markdown(rows: list[Row]) -> str:
    """The rows as a markdown table ('–' where a metric does not apply)."""
    head = "| clip | motion | " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS)]
    for row in rows:
        cells = []
        for key, _, fmt in COLUMNS:
            v = row.metrics.get(key, float("nan"))
            cells.append(fmt.format(v) if np.isfinite(v) else "–")
        lines.append(f"| {row.clip} | {row.motion} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m model_core interaction`: the table for the starter (or --checkpoint)."""
    from ..checkpoint import load_checkpoint
    from ..settings import STARTER, GenerationSettings
    from ..threads import set_threads

    p = argparse.ArgumentParser(prog="python -m model_core interaction", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=str(STARTER))
    p.add_argument("--seconds", type=float, default=6.0, help="longest part of each held-out trial used (s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: physical cores but one)")
    p.add_argument("--no-variants", action="store_true", help="leave out the mirrored and turned actors")
    p.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting other than the add-on's default, as the CLI's --set (repeatable)")
    args = p.parse_args(argv)
    if not (SOLO_ROOT / "bvh").exists():
        print(f"interaction_quality: the single-person trials are not at {SOLO_ROOT}; nothing to measure",
              file=sys.stderr)
        return 2
    set_threads(args.threads)
    model = load_checkpoint(args.checkpoint)
    settings = GenerationSettings().with_assignments(args.assignments)
    clips = held_out_clips(model.skeleton, float(model.fps), args.seconds, with_variants=not args.no_variants)
    changed = f" with {' '.join(args.assignments)}" if args.assignments else ""
    print(f"interaction quality: {args.checkpoint}, the add-on's defaults{changed} (quality {settings.quality}), "
          f"seeds {' '.join(map(str, args.seeds))}, {model.fps:g} fps, held-out clips up to {args.seconds:g} s; "
          f"torso capsules Hips-Neck, radius {TORSO_RADIUS:g} m; fast = root over {FAST_SPEED:g} m/s; "
          f"lowest foot relative to the actor's floor; idle speed over the last {IDLE_SECONDS:g} s of still actors",
          flush=True)
    interaction_report(model, clips, tuple(args.seeds), settings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
