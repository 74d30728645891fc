"""`python -m model_core.research.prior_eval`: does the reactor move like a person? Measured per actor clip.

For each actor clip (held-out single-person CMU trials, the procedural walking actor) and each
checkpoint, the reactor is generated with K seeds over the whole clip, and compared with the
real motion:
- foot sliding (mm/frame) on contact frames (`metrics.foot_sliding`, the evaluate thresholds),
  and the contact share: how many foot-joint frame steps count as contact at all (a foot that
  never stops is never scored, so sliding alone reads a gliding body off its few slow frames);
- mean joint acceleration (mm/frame^2): |p[n+1] - 2 p[n] + p[n-1]| over joints and frames;
- knee flexion range (degrees): 5th..95th percentile of the hip-knee-ankle angle on the frames
  where the person's root moves faster than 0.3 m/s ("during the steps"; all frames when
  fewer than 10 do), mean of both knees;
- variation spread (mm): with each frame's root subtracted, the mean joint distance between
  the K seeds' reactors, over all seed pairs;
- leg bone wobble (mm): how much the leg bones' lengths change within the motion (mean
  |length - its median| over thigh, shin and foot of both legs); a rigid skeleton scores 0;
- root step peak (mm/frame): the root's largest floor-plane step over the clip; where two
  windows join badly the body jumps, faster than the actor ever moves;
- step rate (steps/s while moving): how often the lead foot changes, i.e. the signed distance
  between the feet along the facing direction crosses +-STEP_LEAD metres. A walker alternates
  (about 2 steps/s); a body gliding in a held stance scores ~0 even when its knees flex.
"Real" is the recorded motion of the held-out trials (the actor of that clip); the procedural
actor is compared with the mean of the held-out walking trials. Every reactor comes from the
product's pipeline (`settings.make_pipeline`: the add-on's and the CLI's settings, `--quality`
and `--reaction-strength` as the panel's), without its cleanup stage, and with it under
`--cleanup` (the same seeds, so the same samples before the cleanup).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import metrics as M
from .quality import posture
from ..settings import GenerationSettings, make_pipeline
from ..skeleton import Skeleton

MOVING_SPEED = 0.3   # m/s of the root: the person is stepping
FOOT_HEIGHT, FOOT_SPEED = 0.05, 0.01   # as `evaluate`
STEP_LEAD = 0.05     # metres one foot must lead the other by for a lead change to count


@dataclass(frozen=True)
class MotionStats:
    """What one motion (F, J, 3) at fps measures."""

    foot_sliding: float      # mm/frame
    acceleration: float      # mm/frame^2
    knee_range: float        # degrees
    moving_fraction: float   # frames above MOVING_SPEED
    step_rate: float         # lead-foot changes per second while moving
    stance_stretch: float    # % of its reach the lower foot's leg spans (metrics.stance_leg_stretch)
    contact_share: float     # share of foot-joint frame steps in contact (the sliding's denominator)
    leg_bone_wobble: float   # mm: mean |leg bone length - its median| over frames
    root_step_peak: float    # mm/frame: the root's largest floor-plane step (a jump where windows join)


def knee_angles(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(F, 2) hip-knee-ankle angles in degrees (180 = straight) for the left and right leg."""
    out = []
    for side in ("Left", "Right"):
        hip, knee, ankle = (positions[:, skeleton.index(f"{side}{n}")] for n in ("UpLeg", "Leg", "Foot"))
        a, b = hip - knee, ankle - knee
        cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-9)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=-1)


def moving_frames(positions: np.ndarray, skeleton: Skeleton, fps: float) -> np.ndarray:
    """(F,) True where the root's horizontal speed exceeds MOVING_SPEED."""
    root = positions[:, skeleton.index(skeleton.root)][:, [0, 2]]
    speed = np.linalg.norm(np.gradient(root, axis=0), axis=-1) * fps
    return speed > MOVING_SPEED


def step_rate(positions: np.ndarray, skeleton: Skeleton, fps: float) -> float:
    """Lead-foot changes per second over the moving frames (see the module docstring)."""
    from ..normalization import facing_direction

    moving = moving_frames(positions, skeleton, fps)
    if moving.sum() < 2:
        return 0.0
    forward = facing_direction(positions, skeleton)
    left, right = (positions[:, skeleton.index(f"{side}Foot")] for side in ("Left", "Right"))
    lead = ((left - right) * forward).sum(-1)[moving]
    sign = np.where(lead > STEP_LEAD, 1, np.where(lead < -STEP_LEAD, -1, 0))
    sign = sign[sign != 0]                               # hysteresis: only clear leads count
    changes = int((sign[1:] != sign[:-1]).sum()) if len(sign) > 1 else 0
    return changes / (moving.sum() / fps)


def motion_stats(positions: np.ndarray, skeleton: Skeleton, fps: float) -> MotionStats:
    """Foot sliding, jitter and knee range of one world-space motion (F, J, 3), Y up, metres."""
    p = np.asarray(positions, np.float64)
    feet = p[:, skeleton.indices(skeleton.feet)]
    fs = M.foot_sliding(feet, height_threshold=FOOT_HEIGHT, speed_threshold=FOOT_SPEED)
    acc = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).mean() * 1000.0
    moving = moving_frames(p, skeleton, fps)
    knees = knee_angles(p, skeleton)[moving if moving.sum() >= 10 else slice(None)]
    spread = np.percentile(knees, 95, axis=0) - np.percentile(knees, 5, axis=0)
    return MotionStats(fs.value, float(acc), float(spread.mean()), float(moving.mean()),
                       step_rate(p, skeleton, fps), posture(p, skeleton)["stance_leg_pct"],
                       fs.contact_fraction, leg_bone_wobble(p, skeleton), root_step_peak(p, skeleton))


def root_step_peak(positions: np.ndarray, skeleton: Skeleton) -> float:
    """The root's largest floor-plane step between two frames (mm)."""
    root = positions[:, skeleton.index(skeleton.root)][:, [0, 2]]
    return float(np.linalg.norm(np.diff(root, axis=0), axis=-1).max(initial=0.0) * 1000.0)


def leg_bone_wobble(positions: np.ndarray, skeleton: Skeleton) -> float:
    """Mean |length - median length| (mm) of the thigh, shin and foot bones of both legs."""
    out = []
    for side in ("Left", "Right"):
        chain = [skeleton.index(f"{side}{n}") for n in ("UpLeg", "Leg", "Foot", "ToeBase")]
        for a, b in zip(chain[:-1], chain[1:]):
            length = np.linalg.norm(positions[:, a] - positions[:, b], axis=-1)
            out.append(np.abs(length - np.median(length)).mean())
    return float(np.mean(out) * 1000.0)


def mean_stats(stats: list[MotionStats]) -> MotionStats:
    """Each field's mean over several motions' stats (NaN entries skipped)."""
    return MotionStats(*(float(np.nanmean([getattr(s, f.name) for s in stats]))
                         for f in dataclasses.fields(MotionStats)))


def seed_spread(samples: np.ndarray, skeleton: Skeleton) -> float:
    """Mean joint distance (mm) between K samples (K, F, J, 3) with each frame's root removed."""
    rel = samples - samples[:, :, skeleton.index(skeleton.root)][:, :, None]
    k = len(rel)
    if k < 2:
        return float("nan")
    d = [np.linalg.norm(rel[i] - rel[j], axis=-1).mean() for i in range(k) for j in range(i + 1, k)]
    return float(np.mean(d) * 1000.0)


def actor_clips(skeleton: Skeleton, fps: float, solo_root: str, holdout: tuple[str, ...],
                seconds: float) -> list[tuple[str, np.ndarray, bool]]:
    """(name, positions at fps, is real) for the held-out trials (cut to `seconds`) + the walk."""
    from ..choreography import walking_actor
    from ..motion.resample import resample
    from ..motion.single import load_solo_takes, trial_key

    held = {trial_key(h) for h in holdout}
    clips = []
    for take in load_solo_takes(solo_root, skeleton):
        if trial_key(take.name) in held:
            pos = resample(take.positions, take.fps, fps)
            clips.append((take.name, pos[:int(round(seconds * fps))], True))
    walk, _ = walking_actor(fps)
    clips.append(("procedural walk", walk, False))
    return clips


def generate(model, actor: np.ndarray, samples: int, seed: int, strength: float | None = None,
             clean_up: bool = False, quality: str = GenerationSettings.quality) -> np.ndarray:
    """(K, F, J, 3) reactors to `actor` (at the model's fps) from the product's pipeline."""
    from ..pipeline import ReactionRequest

    settings = GenerationSettings(quality=quality, seed=seed, variations=samples, reaction_strength=strength,
                                  clean_up=clean_up, device="cpu")
    return np.asarray(make_pipeline(model, settings)(ReactionRequest(actor, float(model.fps))))


def main(argv: list[str] | None = None) -> int:
    """CLI: print a markdown table per checkpoint (and the real motion's rows)."""
    from ..checkpoint import load_checkpoint
    from ..config import load_config
    from ..motion.single import trial_key

    p = argparse.ArgumentParser(prog="python -m model_core.research.prior_eval", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, metavar="NAME=PATH")
    p.add_argument("--data", default=None, help="config whose data.solo_root/solo_holdout name the trials "
                                                "(default: the first checkpoint's own data config)")
    p.add_argument("--samples", type=int, default=5)
    p.add_argument("--quality", choices=("fast", "balanced", "best"), default=GenerationSettings.quality,
                   help="the panel's quality (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=8.0, help="longest part of each trial used")
    p.add_argument("--reaction-strength", type=float, default=None, help="the panel's (default: the checkpoint's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--strips", type=Path, default=None, help="folder for picture strips (PNG)")
    p.add_argument("--cleanup", action="store_true",
                   help="also score the same samples after the pipeline's cleanup (what the add-on bakes)")
    args = p.parse_args(argv)
    models = []
    for spec in args.checkpoint:
        name, _, path = spec.rpartition("=")
        models.append((name or Path(path).stem, load_checkpoint(path)))
    data = load_config(args.data).data if args.data else models[0][1].config.data
    skeleton, fps = models[0][1].skeleton, models[0][1].fps
    clips = actor_clips(skeleton, fps, data.solo_root, data.solo_holdout, args.seconds)
    real = {name: motion_stats(pos, skeleton, fps) for name, pos, _ in clips}
    walking = _walking_trials(data.solo_root)
    walks = [real[n] for n, _, is_real in clips if is_real and trial_key(n) in walking] or \
        [real[n] for n, _, is_real in clips if is_real]
    ref_walk = mean_stats(walks)
    print("| clip | motion | foot sliding (mm/frame) | mean accel (mm/frame²) | knee range (°) | "
          "moving | steps/s | stance leg stretch % | contact share | leg bone wobble (mm) | "
          "root step peak (mm/frame) | seed spread, root removed (mm) | slide / real | accel / real | knee / real |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    totals: dict[str, list] = {}
    for name, pos, is_real in clips:
        ref = real[name] if is_real else ref_walk
        label = "real (the actor)" if is_real else "actor (procedural)"
        r = real[name]
        print(f"| {name} | {label} | {r.foot_sliding:.2f} | {r.acceleration:.2f} | {r.knee_range:.1f} | "
              f"{r.moving_fraction:.2f} | {r.step_rate:.2f} | {r.stance_stretch:.1f} | {r.contact_share:.2f} | "
              f"{r.leg_bone_wobble:.1f} | {r.root_step_peak:.0f} | | | | |")
        if not is_real:
            print(f"| {name} | real held-out walks (mean) | {ref.foot_sliding:.2f} | {ref.acceleration:.2f} | "
                  f"{ref.knee_range:.1f} | {ref.moving_fraction:.2f} | {ref.step_rate:.2f} | "
                  f"{ref.stance_stretch:.1f} | {ref.contact_share:.2f} | {ref.leg_bone_wobble:.1f} | "
                  f"{ref.root_step_peak:.0f} | | | | |")
        for mname, model in models:
            common = dict(samples=args.samples, seed=args.seed, strength=args.reaction_strength, quality=args.quality)
            versions = [(mname, generate(model, pos, **common))]
            if args.cleanup:
                versions.append((f"{mname} + cleanup", generate(model, pos, clean_up=True, **common)))
            for label, out in versions:
                _score_row(name, label, out, ref, skeleton, fps, totals)
            if args.strips is not None:
                from ..preview import render_strip
                args.strips.mkdir(parents=True, exist_ok=True)
                frames = list(np.linspace(0, len(pos) - 1, 8).astype(int))
                safe = name.replace(" ", "_")
                for label, out in versions[:2]:
                    render_strip([(pos, (60, 60, 200)), (out[0], (200, 50, 50))], skeleton, frames,
                                 args.strips / f"{safe}_{label.replace(' + ', '_').replace(' ', '_')}.png", panel=200)
    print()
    for mname, rows in totals.items():
        m = {key: float(np.nanmean([r[key] for r in rows])) for key in rows[0]}
        print(f"{mname}: mean over clips: slide/real {m['slide']:.2f}, accel/real {m['accel']:.2f}, "
              f"knee/real {m['knee']:.2f}, seed spread {m['spread']:.1f} mm, step rate/real {m['steps']:.2f}, "
              f"stance leg stretch {m['stretch']:.1f} % (real {m['real stretch']:.1f} %), contact share/real "
              f"{m['contacts']:.2f}, leg bone wobble {m['wobble']:.1f} mm, root step peak/real {m['peak']:.2f}")
    return 0


def _score_row(name: str, mname: str, out: np.ndarray, ref: MotionStats, skeleton: Skeleton, fps: float,
               totals: dict) -> None:
    """Print one reactor row (K samples of one clip) and keep its ratios for the summary."""
    mean = mean_stats([motion_stats(o, skeleton, fps) for o in out])
    spread = seed_spread(out, skeleton)

    def ratio(field: str, guarded: bool = False) -> float:
        real = getattr(ref, field)
        return float("nan") if guarded and not real else getattr(mean, field) / real

    row = {"slide": ratio("foot_sliding"), "accel": ratio("acceleration"), "knee": ratio("knee_range"),
           "spread": spread, "steps": ratio("step_rate", True), "stretch": mean.stance_stretch,
           "real stretch": ref.stance_stretch, "contacts": ratio("contact_share", True), "wobble": mean.leg_bone_wobble,
           "peak": ratio("root_step_peak", True)}
    totals.setdefault(mname, []).append(row)
    print(f"| {name} | reactor {mname} | {mean.foot_sliding:.2f} | {mean.acceleration:.2f} | "
          f"{mean.knee_range:.1f} | {mean.moving_fraction:.2f} | {mean.step_rate:.2f} | "
          f"{mean.stance_stretch:.1f} | {mean.contact_share:.2f} | {mean.leg_bone_wobble:.1f} | "
          f"{mean.root_step_peak:.0f} | {spread:.1f} | "
          f"{row['slide']:.2f} | {row['accel']:.2f} | {row['knee']:.2f} |")


def _walking_trials(solo_root: str) -> set[str]:
    """Trial keys whose description (any trials.csv under solo_root) mentions walking."""
    import csv

    from ..motion.single import trial_key

    out = set()
    for table in Path(solo_root).expanduser().rglob("trials.csv"):
        with open(table, newline="") as f:
            for row in csv.DictReader(f):
                if "walk" in row.get("description", "").lower():
                    out.add(trial_key(Path(row.get("file", "")).stem))
    return out


if __name__ == "__main__":
    sys.exit(main())
