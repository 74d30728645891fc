"""Where does a checkpoint put the reactor, window by window? Single windows beside the demo actor.

    python tools/window_approach.py CHECKPOINT [CHECKPOINT ...] [--strength W] [--seeds 2]

Each of the demo actor's phases (walking up, standing with the hand out, stepping back) is
sampled as one model window on its own, raw (no cleanup), and the line says how far the
actor's root and the reactor's root move toward each other on the floor plane, and their
gap at the window's first and last frame. Then the whole 6 s clip, through the pipeline
with cleanup: the gap every half second. A model that learned "approach" from one pair
take approaches in every window, whatever the actor does; overlapping windows then average
to a reactor that keeps one gap and backs away from an actor who walks up
(docs/results.md, "Windows that all approach").
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PHASES = ((0, "walks up"), (60, "stands, hand out"), (130, "steps back"))


def floor_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Floor-plane distance (..., ) between root positions (..., 3)."""
    return np.linalg.norm((b - a)[..., [0, 2]], axis=-1)


def main(argv: list[str] | None = None) -> int:
    """CLI entry (see the module docstring)."""
    from model_core.research import quality as Q
    from model_core.checkpoint import load_checkpoint
    from model_core.choreography import handshake_actor
    from model_core.settings import GenerationSettings
    from model_core.threads import set_threads

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--strength", type=float, default=None, help="reaction strength (default: each checkpoint's)")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--quality", choices=("fast", "balanced", "best"), default=GenerationSettings.quality,
                   help="the panel's quality (default: the product's)")
    args = p.parse_args(argv)
    set_threads(0)
    for path in args.checkpoints:
        model = load_checkpoint(path)
        skel, fps, window = model.skeleton, model.fps, model.config.data.window
        root = skel.index(skel.root)
        actor = handshake_actor(fps=fps, seconds=6.0)[0]
        sampler = model.config.sampler if args.strength is None else model.config.sampler.at_strength(args.strength)
        print(f"{path} (reaction strength {sampler.reaction_strength:g}, hands "
              f"{sampler.stage_reaction_strength('hand'):g}, quality {args.quality}, {args.seeds} seeds)")
        settings = GenerationSettings(quality=args.quality, reaction_strength=args.strength, device="cpu")
        raw = Q.pipeline_generator(model, dataclasses.replace(settings, clean_up=False))
        for start, what in PHASES:
            a = actor[start:start + window, root]
            r = np.stack([raw(actor[start:start + window], s)[:, root] for s in range(args.seeds)])
            # toward the other person: the drop of the gap each one's own move would make
            actor_in = floor_gap(a[0], r[:, 0]) - floor_gap(a[-1], r[:, 0])
            reactor_in = floor_gap(a[0], r[:, 0]) - floor_gap(a[0], r[:, -1])
            print(f"  one window at frame {start:3d} (actor {what}): actor moves in {actor_in.mean():+.2f} m, "
                  f"reactor moves in {reactor_in.mean():+.2f} m, gap {floor_gap(a[0], r[:, 0]).mean():.2f} "
                  f"-> {floor_gap(a[-1], r[:, -1]).mean():.2f} m")
        clean = Q.pipeline_generator(model, settings)
        out = np.stack([clean(actor, s)[:, root] for s in range(args.seeds)])
        half = max(1, int(round(fps / 2)))
        gaps = floor_gap(actor[None, :, root], out).mean(0)
        print("  whole clip, gap every 0.5 s (m): " + " ".join(f"{g:.2f}" for g in gaps[::half]))
        print("  actor's distance walked from its start (m): "
              + " ".join(f"{d:.2f}" for d in floor_gap(actor[:1, root], actor[:, root])[::half]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
