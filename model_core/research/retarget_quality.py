"""Retargeting quality: does the motion written onto a rig keep what the model's joints do?

Each metric compares one run's retargeted output (the target rig's joints read back through its
mapping, world Y-up metres, the skeleton's joint order) with the same run in model space, beside
the actor on the same rig: the lowest foot over the actor's floor, the share of frames with a
planted foot, the head's height over the shoulders, the arm directions and the pelvis-vs-shoulder
yaw. `retarget_report` runs the CLI's BVH path (`cli.generate`: the pipeline at the add-on's
defaults, fitted to the actor file's bones, retargeted onto the file's own hierarchy with
`rig.retarget` and written as BVH) for BVH actors such as the Character Creator trials in
`../shared/data/cmu_single/bvh`, reads the BVH back and returns one row per actor and seed.

`python -m model_core.research.retarget_quality [--seconds S] [--seeds 0 1] [FILE.bvh ...]`
prints the table (default actors: the held-out walk, run and dance trials 002_02, 002_03, 005_11,
also mirrored left-right).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..skeleton import Skeleton
from .interaction_quality import actor_floor, foot_floor_levels, lowest_foot, mirror, planted_frames

UP = 1
FLOOR = [0, 2]
SOLO_BVH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "cmu_single" / "bvh"
HELD_OUT = ("002_02", "002_03", "005_11")   # walk, run, dance: held out of the starter's training

FLOOR_TOLERANCE = 0.02        # m: the lowest foot's median over the actor's floor, either way ...
FLOOR_ACTOR_FACTOR = 1.25     # ... or up to this times the actor's own median, where that is higher
CONTACT_FACTOR = 0.8          # planted-foot share at least this times the model space's
HEAD_FACTOR = 0.6             # head over the shoulders at least this times the actor's on the rig
ARM_DEGREES = 20.0            # arm segment directions within this of model space (median)
YAW_RANGE = (0.0, 25.0)       # degrees: real walks, runs and dances turn the pelvis 5-20 from the shoulders


# ---- the metrics -------------------------------------------------------------------------------
def lowest_foot_over_floor(motion: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> float:
    """Median over frames of the lowest foot joint's height (m) over the actor's floor (a low
    percentile of the actor's own lowest foot joint on the same rig, `interaction_quality.actor_floor`)."""
    return lowest_foot(motion, actor, skeleton)


def foot_contact_share(motion: np.ndarray, actor: np.ndarray, skeleton: Skeleton, fps: float) -> float:
    """Share of frames (0-1) on which at least one foot is planted by the cleanup's contact rule
    (`interaction_quality.planted_frames`), its floor levels the actor's feet on the same rig."""
    planted = planted_frames(motion, skeleton, fps, foot_floor_levels(actor, skeleton))
    return float(np.any([p for _, _, p in planted], axis=0).mean())


def head_above_shoulders(motion: np.ndarray, skeleton: Skeleton) -> float:
    """Median over frames of the head joint's height (m) over the mean height of the two shoulders."""
    p = np.asarray(motion, np.float64)
    head = p[:, skeleton.index("Head") if "Head" in skeleton.joint_names else -1, UP]
    shoulders = p[:, skeleton.indices([skeleton.left_shoulder, skeleton.right_shoulder]), UP].mean(-1)
    return float(np.median(head - shoulders))


def arm_direction_error(motion: np.ndarray, model: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(F, 4) angles (degrees) between the motion's and the model's arm segments: left shoulder ->
    elbow, left elbow -> wrist, then the right's."""
    p, m = np.asarray(motion, np.float64), np.asarray(model, np.float64)
    out = []
    for arm in (skeleton.left_arm, skeleton.right_arm):
        idx = skeleton.indices(arm)
        for a, b in zip(idx[:-1], idx[1:]):
            u, v = p[:, b] - p[:, a], m[:, b] - m[:, a]
            cos = (u * v).sum(-1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-12)
            out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, -1)


def _line_yaw(p: np.ndarray, left: int, right: int) -> np.ndarray:
    v = p[:, left] - p[:, right]
    return np.arctan2(v[:, FLOOR[0]], v[:, FLOOR[1]])


def pelvis_shoulder_yaw(motion: np.ndarray, skeleton: Skeleton) -> float:
    """Median over frames of the floor-plane angle (degrees, 0-180) between the hip line (left
    minus right hip) and the shoulder line (left minus right shoulder)."""
    p = np.asarray(motion, np.float64)
    hips = _line_yaw(p, skeleton.index(skeleton.left_hip), skeleton.index(skeleton.right_hip))
    shoulders = _line_yaw(p, skeleton.index(skeleton.left_shoulder), skeleton.index(skeleton.right_shoulder))
    return float(np.median(np.degrees(np.abs(np.angle(np.exp(1j * (hips - shoulders)))))))


def motion_row(motion: np.ndarray, model: np.ndarray, actor: np.ndarray, skeleton: Skeleton, fps: float) -> dict:
    """Every metric of one motion (F, J, 3) beside the model-space motion and the actor on the rig."""
    err = arm_direction_error(motion, model, skeleton)
    return {"floor": 100.0 * lowest_foot_over_floor(motion, actor, skeleton),
            "contact": foot_contact_share(motion, actor, skeleton, fps),
            "head": 100.0 * head_above_shoulders(motion, skeleton),
            "arm_median": float(np.median(err)), "arm_p95": float(np.percentile(err, 95)),
            "yaw": pelvis_shoulder_yaw(motion, skeleton)}


def verdicts(rig: dict, model: dict, actor: dict) -> dict:
    """Which done-when criteria a retargeted row meets (True/False per criterion) beside the model
    space and the actor's own row on the same rig."""
    floor_limit = max(100.0 * FLOOR_TOLERANCE, FLOOR_ACTOR_FACTOR * actor["floor"])
    return {"floor_ok": -100.0 * FLOOR_TOLERANCE <= rig["floor"] <= floor_limit,
            "contact_ok": rig["contact"] >= CONTACT_FACTOR * model["contact"],
            "head_ok": rig["head"] >= HEAD_FACTOR * actor["head"],
            "arm_ok": rig["arm_median"] <= ARM_DEGREES,
            "yaw_ok": YAW_RANGE[0] <= rig["yaw"] <= YAW_RANGE[1]}


# ---- the CLI's BVH path ------------------------------------------------------------------------
def trimmed_bvh(source: str | Path, out: str | Path, seconds: float, skip_first: bool = True) -> Path:
    """A copy of a BVH file with at most `seconds` of its motion (without frame 0, the Character
    Creator converter's T-pose, when `skip_first`)."""
    from ..motion.bvh import BvhMotion, read_bvh, write_bvh

    m = read_bvh(source)
    start = 1 if skip_first and m.num_frames > 1 else 0
    n = max(2, int(round(seconds * m.fps)))
    write_bvh(out, BvhMotion(m.skeleton, m.frame_time, m.motion[start:start + n]))
    return Path(out)


@dataclass(frozen=True)
class RetargetRun:
    """One run through the CLI's BVH path: the actor's, the model-space, the fitted (the joints the
    BVH writer retargets) and the retargeted (read back from the BVH) joints (F, J, 3)."""

    actor: np.ndarray
    model: np.ndarray
    fitted: np.ndarray
    rig: np.ndarray
    fps: float
    skeleton: Skeleton


def bvh_run(model, actor_bvh: str | Path, seed: int = 0, settings=None, mirrored: bool = False,
            workdir: str | Path | None = None) -> RetargetRun:
    """Generate for a BVH actor as `python -m model_core generate --actor X.bvh --out Y.bvh` does
    (`settings`: the add-on's defaults), and read the written BVH back through the actor's
    mapping; the model-space joints are the same sample before the fit to the file's bones.
    mirrored: the actor's joints mirrored left-right first (written on the same hierarchy)."""
    from ..cli import generate as G
    from ..pipeline import ReactionRequest
    from ..settings import GenerationSettings, make_pipeline

    skeleton = model.skeleton
    settings = dataclasses.replace(settings or GenerationSettings(), seed=int(seed))
    clip = G.read_clip(Path(actor_bvh), None, "actor", skeleton=skeleton, report=False)
    actor = clip.pick(skeleton)
    if mirrored:
        actor = mirror(actor, skeleton)
    pipe = make_pipeline(model, settings)
    request = ReactionRequest(actor, clip.fps, None, None, first_frame=0, frame_label="file frame")
    model_space = pipe.run(request).run_to_end()
    fitted = pipe.fit(model_space, dataclasses.replace(request, rest=actor[0]))
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        out = Path(tmp) / "reactor.bvh"
        G.write_result(out, fitted[:1], clip, skeleton, settings.seed)
        back = G.read_clip(out, clip.scale, "reactor", skeleton=skeleton, report=False)
        rig = back.pick(skeleton)
    return RetargetRun(actor, model_space[0], fitted[0], rig, float(clip.fps), skeleton)


@dataclass(frozen=True)
class Row:
    """One table row: the actor, whose motion ('actor on the rig', 'model space', 'rig, seed N')
    and its metrics (with the verdicts on retargeted rows)."""

    actor: str
    motion: str
    metrics: dict


def run_rows(name: str, run: RetargetRun, seed: int) -> list[Row]:
    """The actor's, the model space's and the retargeted output's rows of one run."""
    actor = motion_row(run.actor, run.actor, run.actor, run.skeleton, run.fps)
    model = motion_row(run.model, run.model, run.actor, run.skeleton, run.fps)
    rig = motion_row(run.rig, run.model, run.actor, run.skeleton, run.fps)
    rig.update(verdicts(rig, model, actor))
    return [Row(name, "actor on the rig", actor), Row(name, f"model space, seed {seed}", model),
            Row(name, f"rig, seed {seed}", rig)]


def retarget_report(model, actors: list[str | Path], seeds: tuple[int, ...] = (0, 1), settings=None,
                    seconds: float | None = 6.0, mirrored: bool = True, file: TextIO | None = sys.stdout) -> list[Row]:
    """Rows (actor, motion, metrics) for each BVH actor (cut to `seconds`, None: whole), each
    mirrored too, and each seed, through the CLI's BVH path (`bvh_run`); the table goes to `file`
    (None: not printed)."""
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        for path in actors:
            path = Path(path)
            source = path if seconds is None else trimmed_bvh(path, Path(tmp) / path.name, seconds)
            for flip in (False, True) if mirrored else (False,):
                name = path.stem + (", mirrored" if flip else "")
                for seed in seeds:
                    run = bvh_run(model, source, seed, settings, mirrored=flip, workdir=tmp)
                    new = run_rows(name, run, seed)
                    rows.extend(new if seed == seeds[0] else new[1:])
                if file is not None:
                    print(f"  {name}: done", file=sys.stderr, flush=True)
    if file is not None:
        print(markdown(rows), file=file, flush=True)
    return rows


COLUMNS = (("floor", "lowest foot (cm)", "{:+.1f}"), ("contact", "foot contact", "{:.0%}"),
           ("head", "head over shoulders (cm)", "{:.1f}"), ("arm_median", "arm dir err median (°)", "{:.1f}"),
           ("arm_p95", "arm dir err p95 (°)", "{:.1f}"), ("yaw", "pelvis vs shoulder yaw (°)", "{:.0f}"))
VERDICTS = ("floor_ok", "contact_ok", "head_ok", "arm_ok", "yaw_ok")


def markdown(rows: list[Row]) -> str:
    """The rows as a markdown table; retargeted rows also list the criteria they miss."""
    head = "| actor | motion | " + " | ".join(h for _, h, _ in COLUMNS) + " | misses |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS) + "---|"]
    for row in rows:
        cells = [fmt.format(row.metrics[k]) if np.isfinite(row.metrics.get(k, np.nan)) else "–"
                 for k, _, fmt in COLUMNS]
        misses = [k[:-3] for k in VERDICTS if row.metrics.get(k) is False]
        flag = ", ".join(misses) if misses else ("–" if VERDICTS[0] not in row.metrics else "none")
        lines.append(f"| {row.actor} | {row.motion} | " + " | ".join(cells) + f" | {flag} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m model_core.research.retarget_quality`: the table for the starter (or --checkpoint)."""
    from ..checkpoint import load_checkpoint
    from ..settings import STARTER
    from ..threads import set_threads

    p = argparse.ArgumentParser(prog="python -m model_core.research.retarget_quality",
                                description=__doc__.splitlines()[0])
    p.add_argument("actors", nargs="*", help="BVH actors (default: the held-out Character Creator trials)")
    p.add_argument("--checkpoint", default=str(STARTER))
    p.add_argument("--seconds", type=float, default=6.0, help="longest part of each actor used (s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--no-mirror", action="store_true", help="leave out the mirrored actors")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: physical cores but one)")
    args = p.parse_args(argv)
    actors = args.actors or [SOLO_BVH / f"{n}.bvh" for n in HELD_OUT]
    absent = [str(a) for a in actors if not Path(a).is_file()]
    if absent:
        print(f"retarget_quality: actor files not found: {', '.join(absent)}", file=sys.stderr)
        return 2
    set_threads(args.threads)
    model = load_checkpoint(args.checkpoint)
    print(f"retarget quality: {args.checkpoint}, the add-on's defaults, seeds {' '.join(map(str, args.seeds))}, "
          f"actors cut to {args.seconds:g} s; lowest foot over the actor's floor on the rig; done when "
          f"floor within ±{100 * FLOOR_TOLERANCE:g} cm (or {FLOOR_ACTOR_FACTOR:g}x the actor's), contact >= "
          f"{CONTACT_FACTOR:g}x model space, head >= {HEAD_FACTOR:g}x the actor's, arm error <= {ARM_DEGREES:g}°, "
          f"yaw {YAW_RANGE[0]:g}-{YAW_RANGE[1]:g}°", flush=True)
    retarget_report(model, actors, tuple(args.seeds), seconds=args.seconds, mirrored=not args.no_mirror)
    return 0


if __name__ == "__main__":
    sys.exit(main())
