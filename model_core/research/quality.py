"""Motion-quality check: the product's pipeline on three actors, scored against real motion.

The three actors: the CMU pair's actor (`a.bvh`), the procedural demo actor
(`choreography.handshake_actor`) and a 10 s actor made by playing `a.bvh` forward and back.
Each reactor is scored with `metrics.motion_quality` next to the actor's own numbers and the
real reactor's (`b.bvh`), so a seam, jitter or sliding foot shows as a ratio to real motion;
the closest approach to the actor (roots, wrists) shows whether the interaction still happens.
`python -m model_core quality` prints the table (also part of `make bench`). Every reactor comes
from `settings.make_pipeline` with the product's settings (`GenerationSettings`: the add-on's and
the CLI's defaults, `--quality` and `--reaction-strength` as the panel's), so the numbers are
those of what ships: resampling, the sampler and its repairs, the cleanup and the fit.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import metrics as M
from .cmu_take import CMU_TAKE, cmu_pair  # noqa: F401  (the tables' actor; tests read it here too)
from ..repairs.cleanup import leg_chains
from ..settings import GenerationSettings, make_pipeline
from ..skeleton import Skeleton



@dataclass(frozen=True)
class ActorClip:
    """One test actor at the model's fps (world, Y-up metres), with the real partner if known."""

    name: str
    actor: np.ndarray
    reactor: np.ndarray | None = None


def ping_pong(clip: np.ndarray, frames: int) -> np.ndarray:
    """The clip played forward, backward, forward... until it has `frames` frames."""
    cycle = np.concatenate([clip, clip[-2:0:-1]])
    reps = int(np.ceil(frames / len(cycle)))
    return np.concatenate([cycle] * reps)[:frames]


def test_actors(skeleton: Skeleton, fps: float, take: Path = CMU_TAKE, long_seconds: float = 10.0) -> list[ActorClip]:
    """The CMU actor (with its real reactor), the demo actor and the ping-pong CMU actor."""
    from ..choreography import handshake_actor

    actor, reactor = cmu_pair(skeleton, fps, take)
    demo, _ = handshake_actor(fps=fps, seconds=6.0)
    long = ping_pong(actor, int(round(long_seconds * fps)))
    return [ActorClip("CMU a.bvh", actor, reactor), ActorClip("demo actor", demo),
            ActorClip(f"{long_seconds:g} s ping-pong a.bvh", long)]


def body_bones_full(skeleton: Skeleton) -> np.ndarray:
    """Body bones (child, parent) as indices into the full joint array."""
    return skeleton.body_indices[skeleton.body_bones]


def score(positions: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> M.MotionQuality:
    """motion_quality of world joint tracks (..., N, J, 3) on the actor's floor."""
    feet = skeleton.indices(skeleton.feet)
    return M.motion_quality(positions, root=skeleton.index(skeleton.root), feet=feet,
                            bones=body_bones_full(skeleton), floor=M.floor_height(actor[:, feet]))


Generator = Callable[[np.ndarray, int], np.ndarray]   # (actor world (N, J, 3), seed) -> (N, J, 3)

COLUMNS = (("root_step_max", "root step max"), ("root_step_p99", "root step p99"),
           ("root_step_spike", "root step spike"),
           ("joint_step_max", "joint step max"), ("joint_step_p99", "joint step p99"),
           ("acceleration", "mean accel"), ("foot_sliding", "foot slide"),
           ("floor_max_depth", "under floor max"), ("floor_fraction_over_1cm", "frames >1 cm under"),
           ("bone_std", "bone std"), ("stance_leg_pct", "stance leg stretch %"),
           ("root_gap_min", "closest roots"), ("hand_gap_min", "closest hands"))


def posture(positions: np.ndarray, skeleton: Skeleton) -> dict:
    """The standing leg's stretch in % of its reach (`metrics.stance_leg_stretch`): a crouch is low."""
    legs = [leg[:3] for leg in leg_chains(skeleton)]
    return {"stance_leg_pct": 100.0 * M.stance_leg_stretch(positions, legs)}


def closeness(positions: np.ndarray, actor: np.ndarray, skeleton: Skeleton) -> dict:
    """The reactor's closest approach to the actor (mm): roots on the floor plane, and wrists."""
    root, hands = M.closest_approach(positions, actor, skeleton.index(skeleton.root),
                                     skeleton.indices([skeleton.left_wrist, skeleton.right_wrist]))
    return {"root_gap_min": root, "hand_gap_min": hands}


def quality_table(generate: Generator, skeleton: Skeleton, fps: float, seeds: tuple[int, ...] = (0,),
                  take: Path = CMU_TAKE) -> list[tuple[str, str, dict]]:
    """Rows (clip, who, metrics) for the actor, the real reactor (CMU) and the generated reactor."""
    rows = []
    real = None
    for clip in test_actors(skeleton, fps, take):
        rows.append((clip.name, "actor", score(clip.actor, clip.actor, skeleton).as_dict()
                     | posture(clip.actor, skeleton)))
        if clip.reactor is not None:
            real = clip.reactor
            rows.append((clip.name, "real reactor b.bvh", score(real, clip.actor, skeleton).as_dict()
                         | posture(real, skeleton) | closeness(real, clip.actor, skeleton)))
        started = time.perf_counter()
        out = np.stack([generate(clip.actor, s) for s in seeds])
        row = (score(out, clip.actor, skeleton).as_dict() | posture(out, skeleton)
               | closeness(out, clip.actor, skeleton))
        row["seconds"] = (time.perf_counter() - started) / len(seeds)
        rows.append((clip.name, "generated", row))
    return rows


def markdown(rows: list[tuple[str, str, dict]]) -> str:
    """The rows as a markdown table (mm, mm/frame, mm/frame²)."""
    head = "| clip | motion | " + " | ".join(h for _, h in COLUMNS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS)]
    for clip, who, r in rows:
        cells = []
        for key, _ in COLUMNS:
            v = r.get(key, float("nan"))
            cells.append("–" if not np.isfinite(v) else (f"{100 * v:.0f}%" if "fraction" in key else f"{v:.1f}"))
        lines.append(f"| {clip} | {who} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def raised_arm_keys(reactor: np.ndarray, skeleton: Skeleton, frames: list[int], degrees: float = 60.0) -> np.ndarray:
    """Key poses unlike the model's: `reactor` (N, J, 3) with the right arm raised by `degrees`
    about the shoulder (sideways axis) on the given frames; other frames are left as they are."""
    keys = np.array(reactor, np.float64, copy=True)
    shoulder = skeleton.index(skeleton.right_arm[0])
    arm = [j for j in range(skeleton.num_joints) if j == shoulder or skeleton.descends(j, shoulder)]
    a = np.radians(degrees)
    for f in frames:
        pose = keys[f]
        across = pose[skeleton.index(skeleton.left_shoulder)] - pose[shoulder]
        axis = np.cross(across, [0.0, 1.0, 0.0])   # forward
        axis /= np.linalg.norm(axis)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
        pose[arm] = (pose[arm] - pose[shoulder]) @ rot.T + pose[shoulder]
    return keys


def pipeline_generator(model, settings: GenerationSettings | None = None) -> Generator:
    """Generate through the product's pipeline (`make_pipeline(model, settings)`, the seed per
    call) at the model's fps; settings default to the product's, on the CPU."""
    from ..pipeline import ReactionRequest

    settings = settings or GenerationSettings(device="cpu")

    def generate(actor: np.ndarray, seed: int) -> np.ndarray:
        pipe = make_pipeline(model, dataclasses.replace(settings, seed=seed))
        return pipe(ReactionRequest(actor, model.fps))[0]

    return generate


def inbetween_rows(pipe, skeleton: Skeleton, fps: float, take: Path = CMU_TAKE) -> list[str]:
    """Markdown rows: two keys unlike the model's pose (`raised_arm_keys` at N/3 and 2N/3) on each
    test actor, through `pipe` (a ReactionPipeline, e.g. `make_pipeline(model, settings)`): key
    error, the largest one-frame joint step within +-5 frames of a key against 1.5x the actor's
    largest, foot sliding within +-8 frames."""
    from ..pipeline import ReactionRequest
    from ..sampler import Constraints

    feet = skeleton.indices(skeleton.feet)
    rows = []
    for clip in test_actors(skeleton, fps, take):
        base = pipe(ReactionRequest(clip.actor, fps))[0]
        frames = [len(clip.actor) // 3, 2 * len(clip.actor) // 3]
        keys = raised_arm_keys(base, skeleton, frames)
        out = pipe(ReactionRequest(clip.actor, fps, Constraints.keyframes(frames, keys)))[0]
        near = np.zeros(len(out), dtype=bool)
        for f in frames:
            near[max(0, f - 8):f + 9] = True
        slide = M.foot_sliding(out[near][:, feet], height_threshold=0.05, speed_threshold=0.01).value
        error = np.linalg.norm(out[frames] - keys[frames], axis=-1).max() * 1000
        limit = 1.5 * M.frame_steps(clip.actor).max() * 1000
        rows.append(f"| {clip.name} | {error:.1f} | {M.key_step(out, frames):.1f} ({limit:.1f}) | "
                    f"{'–' if not np.isfinite(slide) else f'{slide:.2f}'} |")
    return rows


def pin_rows(pipe, skeleton: Skeleton, fps: float, take: Path = CMU_TAKE) -> list[str]:
    """Markdown rows: the reactor's right wrist pinned on the actor's right wrist over the middle
    third of each test actor, through `pipe` (a ReactionPipeline): pin error, the root's largest
    floor-plane step once the pin and its easing are over against max(1.5x the actor's largest,
    the relocation speed), and how much the forearm's length varies (bones are kept: 0 where every
    pin is within reach)."""
    from ..pipeline import ReactionRequest
    from ..sampler import Constraints

    sampler = pipe.sampler.config
    wrist, root = skeleton.index(skeleton.right_wrist), skeleton.index(skeleton.root)
    elbow = skeleton.index(skeleton.right_arm[1])
    rows = []
    for clip in test_actors(skeleton, fps, take):
        n = len(clip.actor)
        first, last = n // 3, 2 * n // 3
        mask = np.zeros(clip.actor.shape[:2], dtype=bool)
        mask[first:last + 1, wrist] = True
        out = pipe(ReactionRequest(clip.actor, fps, Constraints(mask, clip.actor)))[0]
        error = np.linalg.norm(out[mask] - clip.actor[mask], axis=-1).max() * 1000
        after = last + sampler.constraint_falloff + 1
        step = lambda x: np.linalg.norm(np.diff(x[:, root][:, [0, 2]], axis=0), axis=-1) * 1000  # noqa: E731
        limit = max(1.5 * step(clip.actor).max(), 1000 * sampler.relocation_speed / fps)
        forearm = np.linalg.norm(out[:, wrist] - out[:, elbow], axis=-1) * 1000
        rows.append(f"| {clip.name} | {first}-{last} | {error:.1f} | {step(out)[after:].max(initial=0):.1f} "
                    f"({limit:.1f}) | {np.ptp(forearm):.1f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    """`python -m model_core quality`: the table for the starter (or --checkpoint), with and without cleanup."""
    from ..checkpoint import load_checkpoint
    from ..settings import STARTER

    p = argparse.ArgumentParser(prog="python -m model_core quality", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=str(STARTER))
    p.add_argument("--quality", choices=("fast", "balanced", "best"), default=GenerationSettings.quality,
                   help=f"the panel's quality (default: {GenerationSettings.quality}, the add-on's and the CLI's)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: physical cores but one)")
    p.add_argument("--seeds", type=int, default=2, help="seeds 0..S-1, pooled")
    p.add_argument("--reaction-strength", type=float, default=None,
                   help="the panel's reaction strength (default: the checkpoint's)")
    p.add_argument("--long-minutes", type=float, default=0.0,
                   help="also time a ping-pong a.bvh clip this long through the pipeline and print its peak memory")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="which tables: motion (this module's), interaction (`interaction_quality`: clearance, "
                        "travel, feet, timing beside held-out actors), retarget (`retarget_quality`: the CLI's "
                        "BVH on the Character Creator rig against model space); default: all three")
    args = p.parse_args(argv)
    if not (CMU_TAKE / "a.bvh").exists():
        print(f"quality: the CMU take is not at {CMU_TAKE}; nothing to measure", file=sys.stderr)
        return 2
    from ..threads import set_threads
    set_threads(args.threads)
    model = load_checkpoint(args.checkpoint)
    settings = GenerationSettings(quality=args.quality, reaction_strength=args.reaction_strength, device="cpu")
    pipe = make_pipeline(model, settings)   # seed 0: the key and pin tables
    print(f"motion quality: {args.checkpoint}, quality {args.quality} ({pipe.sampler.config.method}, "
          f"{pipe.sampler.config.steps} steps), seeds "
          f"0..{args.seeds - 1}"
          f"{f', reaction strength {args.reaction_strength:g}' if args.reaction_strength is not None else ''}"
          f"; mm, mm/frame, mm/frame² at {model.fps:g} fps")
    if "motion" in args.parts:
        motion_tables(model, settings, pipe, args)
    if "interaction" in args.parts:
        from .interaction_quality import SOLO_ROOT, held_out_clips, interaction_report

        if (SOLO_ROOT / "bvh").exists():
            print("\ninteraction beside held-out actors, mirrored and turned, seeds 0 1 (python -m model_core "
                  "interaction): torso capsule gap, backwards when fast, toe yaw, wrist step, floor, idle, "
                  "acceleration, palms while the actor's hand is out", flush=True)
            interaction_report(model, held_out_clips(model.skeleton, float(model.fps)), (0, 1), settings)
    if "retarget" in args.parts:
        from .retarget_quality import HELD_OUT, SOLO_BVH, retarget_report

        if SOLO_BVH.exists():
            print("\nretargeted onto the Character Creator rig (the CLI's BVH), seeds 0 1, against model space",
                  flush=True)
            retarget_report(model, [SOLO_BVH / f"{name}.bvh" for name in HELD_OUT], (0, 1), settings)
    if args.long_minutes > 0:
        long_clip(model, args.long_minutes, settings)
    return 0


PARTS = ("motion", "interaction", "retarget")


def motion_tables(model, settings: GenerationSettings, pipe, args) -> None:
    """The motion-quality tables (with and without cleanup), the in-between and the pin rows."""
    for cleanup in (False, True):
        rows = quality_table(pipeline_generator(model, dataclasses.replace(settings, clean_up=cleanup)),
                             model.skeleton, model.fps, tuple(range(args.seeds)))
        if cleanup:
            rows = [r for r in rows if r[1] == "generated"]
        print(f"\n{'with' if cleanup else 'without'} cleanup\n" + markdown(rows), flush=True)
    head = ("| clip | key error max (mm) | max joint step within ±5 frames of a key (limit) | "
            "foot sliding within ±8 frames (mm/frame) |\n|---|---:|---:|---:|")
    rows = inbetween_rows(pipe, model.skeleton, model.fps)
    print(f"\nin-between, two raised-arm keys, seed 0, with cleanup\n{head}\n" + "\n".join(rows), flush=True)
    rows = pin_rows(pipe, model.skeleton, model.fps)
    print("\nright wrist pinned on the actor's right wrist over the middle third, seed 0, with cleanup\n"
          "| clip | pinned frames | pin error max (mm) | root step max after the pin (limit) | "
          "forearm length range (mm) |\n|---|---|---:|---:|---:|\n" + "\n".join(rows), flush=True)


def long_clip(model, minutes: float, settings: GenerationSettings | None = None) -> None:
    """Time and peak memory (ru_maxrss) of one generation of a long ping-pong clip through the
    product's pipeline (sampling, repairs, cleanup, fit)."""
    import resource

    from ..pipeline import ReactionRequest

    settings = settings or GenerationSettings(device="cpu")
    actor = ping_pong(cmu_pair(model.skeleton, model.fps)[0], int(round(minutes * 60 * model.fps)))
    pipe = make_pipeline(model, settings)
    started = time.perf_counter()
    pipe(ReactionRequest(actor, model.fps))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\n{minutes:g} min clip ({len(actor)} frames, {pipe.sampler.config.window_batch} windows per network "
          f"call, quality {settings.quality}): {time.perf_counter() - started:.0f} s, peak RSS {peak:.0f} MB",
          flush=True)
