"""The demo (README's first command): python -m remos_blender.demo [--out out] [--steps 50]

Builds a scene with two CMU-named rigs, keys an actor performance made by the project's own
code (walk up, reach out, shake hands, step back), generates the reaction with the starter
model through the add-on's operator, bakes it, and writes out/demo.blend and out/demo.png.
Needs nothing beyond the repository.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy
import numpy as np


def _stage(timings: dict, name: str, start: float) -> float:
    now = time.perf_counter()
    timings[name] = now - start
    print(f"  {name:<28s} {timings[name]:6.2f} s", flush=True)
    return now


def main(argv: list[str] | None = None) -> int:
    """Build, generate, bake, save; prints where the files are and stage timings."""
    p = argparse.ArgumentParser(prog="python -m remos_blender.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--steps", type=int, default=50, help="DDIM steps (default 50)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--seconds", type=float, default=6.0, help="length of the actor performance")
    p.add_argument("--checkpoint", default="", help="checkpoint (default: the bundled starter)")
    args = p.parse_args(argv)

    import remos_blender
    from remos_blender import model_bridge, rig_mapping, scene_io
    from remos_blender.bake import assign_result, bake_reaction
    from remos_blender.rig_builder import build_cmu_rig
    core = model_bridge.core_module
    handshake_actor = core("choreography").handshake_actor
    preview = core("preview")

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    print("ReMoS demo", flush=True)
    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    remos_blender.register()
    try:
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 30, 1.0
        positions, skeleton = handshake_actor(fps=30.0, seconds=args.seconds)
        frames = positions.shape[0]
        scene.frame_start, scene.frame_end = 1, frames
        actor = build_cmu_rig("Actor")
        mapping = rig_mapping.resolve_mapping(actor, skeleton)
        action = bake_reaction(actor, scene_io.from_model_space(positions, scene), mapping, skeleton,
                               1, "Actor_handshake_blocking")
        assign_result(actor, action, keep_previous=False)
        t = _stage(timings, "scene + actor keys", t0)

        settings = scene.remos
        settings.actor = actor
        with bpy.context.temp_override(active_object=actor, selected_objects=[actor]):
            bpy.ops.remos.create_reactor()
        reactor = settings.reactor
        if args.checkpoint:
            settings.checkpoint = args.checkpoint
        settings.sampler, settings.steps, settings.seed = "DDIM", args.steps, args.seed
        result = bpy.ops.remos.generate_reaction()
        if result != {"FINISHED"}:
            print(f"generation did not finish: {settings.status}", file=sys.stderr)
            return 1
        t = _stage(timings, f"generate + bake ({frames} frames)", t)

        blend = out / "demo.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        tracks = []
        for obj, colour in ((actor, preview.ACTOR_RGB), (reactor, preview.REACTOR_RGB)):
            m = rig_mapping.resolve_mapping(obj, skeleton)
            world = scene_io.read_joint_tracks(depsgraph, obj, m, skeleton, 1, frames)
            tracks.append((scene_io.to_model_space(world, scene), colour))
        picks = [int(round(x)) for x in np.linspace(0, frames - 1, 8)]
        png = preview.render_strip(tracks, skeleton, picks, out / "demo.png", panel=200)
        _stage(timings, "save .blend + picture", t)
        summary = f"reactor action: {settings.last_actions} (seed {settings.last_seed})"
    finally:
        remos_blender.unregister()
    print(f"wrote {blend}\nwrote {png}\n{summary}; total {sum(timings.values()):.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
