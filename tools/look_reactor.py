"""Look at one checkpoint's reactor closely: a root-centred picture strip and where its jitter
and speed come from.

    python tools/look_reactor.py CHECKPOINT [--actor walk|demo|pingpong] [--frames 0:120:8]
                                 [--seeds 2] [--strip out/look.png] [--cleanup] [--strength W]
                                 [--quality fast|balanced|best]

The reactor comes from the product's pipeline (`settings.make_pipeline`, the add-on's and the
CLI's settings): without its cleanup stage by default, with it under --cleanup.

It first prints the model's standardization std of the root and a foot (how much of the
loss a step's leg swing gets). The strip draws the reactor (seed 0) side view with every frame centred on its own root, so
the legs are large enough to see whether they step. The printout gives, per seed, the mean
acceleration (mm/frame²) of all joints, the root, the body relative to the root and the
hand joints, the knee range and step rate of `prior_eval`, and the fastest second of the
root path (distance travelled, top speed, distance to the actor). The actor's own row comes
first. `pingpong` is a 10 s actor (`a.bvh` forward and back; needs ../shared/data).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model_core.research import metrics as M  # noqa: E402
from model_core.research import prior_eval as P  # noqa: E402


def actor_clip(name: str, skeleton, fps: float) -> np.ndarray:
    """The named test actor at fps (world, Y-up metres)."""
    from model_core.research import quality as Q
    from model_core.choreography import handshake_actor, walking_actor

    if name == "walk":
        return walking_actor(fps)[0]
    if name == "demo":
        return handshake_actor(fps=fps, seconds=6.0)[0]
    return [c for c in Q.test_actors(skeleton, fps) if "ping-pong" in c.name][0].actor


def describe(motion: np.ndarray, actor: np.ndarray, skeleton, fps: float) -> str:
    """One line: where the acceleration sits, knees, steps, the fastest second of the root."""
    body, hands = motion[:, skeleton.body_indices], motion[:, skeleton.hand_indices]
    root = body[:, skeleton.body_root:skeleton.body_root + 1]
    stats = P.motion_stats(motion, skeleton, fps)
    path = motion[:, skeleton.index(skeleton.root)][:, [0, 2]]
    step = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    second = max(1, int(round(fps)))
    travel = np.convolve(step, np.ones(second), "valid")
    start = int(travel.argmax())
    gap = np.linalg.norm(path[start] - actor[start, skeleton.index(skeleton.root)][[0, 2]])
    return (f"accel all {M.mean_acceleration(motion):5.1f} root {M.mean_acceleration(root):5.1f} "
            f"pose {M.mean_acceleration(body - root):5.1f} hands {M.mean_acceleration(hands):5.1f} | "
            f"slide {stats.foot_sliding:4.2f} mm/frame on {stats.contact_share:.0%} contacts | knee range {stats.knee_range:5.1f} deg, "
            f"{stats.step_rate:4.2f} steps/s | fastest second: "
            f"frames {start}-{start + second}, {travel[start]:.2f} m, top {step.max() * fps:.2f} m/s, "
            f"{gap:.2f} m from the actor")


def main(argv: list[str] | None = None) -> int:
    """CLI entry (see the module docstring)."""
    from model_core.checkpoint import load_checkpoint
    from model_core.pipeline import ReactionRequest
    from model_core.preview import render_strip
    from model_core.settings import GenerationSettings, make_pipeline
    from model_core.threads import set_threads

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--actor", choices=["walk", "demo", "pingpong"], default="walk")
    p.add_argument("--frames", default="0:120:8", help="start:stop:step of the strip's frames")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--strip", type=Path, default=Path("out/look.png"))
    p.add_argument("--cleanup", action="store_true", help="look at the pipeline's cleaned output instead")
    p.add_argument("--strength", type=float, default=None,
                   help="the panel's reaction strength (default: the checkpoint's)")
    p.add_argument("--quality", choices=("fast", "balanced", "best"), default=GenerationSettings.quality,
                   help="the panel's quality (default: %(default)s)")
    args = p.parse_args(argv)
    set_threads(0)
    model = load_checkpoint(args.checkpoint)
    skel, fps = model.skeleton, model.fps
    actor = actor_clip(args.actor, skel, fps)
    settings = GenerationSettings(quality=args.quality, seed=0, variations=args.seeds,
                                  reaction_strength=args.strength, clean_up=args.cleanup, device="cpu")
    pipe = make_pipeline(model, settings)
    out = np.asarray(pipe(ReactionRequest(actor, fps)))
    sampler_cfg = pipe.sampler.config
    print(f"{args.checkpoint}, actor {args.actor} ({len(actor)} frames at {fps:g} fps), the product's pipeline "
          f"at quality {args.quality} ({sampler_cfg.method} {sampler_cfg.steps}), reaction strength "
          f"{sampler_cfg.reaction_strength:g}, {'with' if args.cleanup else 'without'} its cleanup")
    std = model.body_std.numpy()
    layout = "root-relative" if getattr(model, "mixes_joints", lambda _: False)("body") else "window"
    foot = skel.body_names.index("LeftFoot")
    print(f"standardization ({layout} body): std x/z of the root {std[skel.body_root, 0]:.2f}/"
          f"{std[skel.body_root, 2]:.2f} m, of the left foot {std[foot, 0]:.2f}/{std[foot, 2]:.2f} m")
    print(f"actor:  {describe(actor, actor, skel, fps)}")
    for k, motion in enumerate(out):
        print(f"seed {k}: {describe(motion, actor, skel, fps)}")
    lo, hi, step = (int(x) for x in args.frames.split(":"))
    centred = out[0] - np.concatenate([out[0][:, :1, :1], np.zeros_like(out[0][:, :1, :1]),
                                       out[0][:, :1, 2:]], axis=-1)
    args.strip.parent.mkdir(parents=True, exist_ok=True)
    render_strip([(centred, (200, 50, 50))], skel, list(range(lo, min(hi, len(actor)), step)), args.strip, panel=160)
    print(f"wrote {args.strip}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
