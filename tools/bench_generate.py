"""Generation benchmark (real bpy): UI tick times of the modal job and generate-to-baked seconds.

Usage: .venv/bin/python tools/bench_generate.py [--seconds 10] [--quality FAST] [--steps 5]
       [--checkpoint PATH] [--threads N] [--reaction-strength W] [--json]
A keyed CMU-named actor and a reactor made by Create reactor; the job is ticked exactly as the
modal operator ticks it (budget 0.08 s per tick), then baked. Without --checkpoint it uses the
bundled starter model, or a random-weight `cpu` config model when none is installed.
Button-to-keys is read + sample + bake (the checkpoint load is cached after the first run).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402  (first: it puts addon_utils on the path)
import addon_utils  # noqa: E402
import numpy as np  # noqa: E402



def _checkpoint(path: str | None) -> Path:
    from remos_blender import model_bridge
    if path:
        return Path(path)
    found = model_bridge.default_checkpoint()
    if found is not None:
        return found
    from model_core.checkpoint import save_checkpoint
    from model_core.config import load_config
    from model_core.model import ReMoS
    from model_core.skeleton import preset
    model = ReMoS.from_config(load_config("cpu"), preset("cmu"), fps=30.0, window=32)
    return save_checkpoint(Path(tempfile.mkdtemp()) / "random_cpu.pt", model)


def job_threads() -> int:
    """Torch's CPU threads as the add-on set them for the run."""
    import torch
    return torch.get_num_threads()


def main(argv=None) -> None:
    """Run the benchmark and print a small table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="clip length at 30 fps")
    ap.add_argument("--quality", default=None, choices=["FAST", "BALANCED", "BEST"],
                    help="the panel's Quality (default: the add-on's)")
    ap.add_argument("--steps", type=int, default=None, help="the Advanced denoising steps (default: the quality's)")
    ap.add_argument("--threads", type=int, default=0, help="CPU threads (0: the add-on's default)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--device", default="CPU", choices=["AUTO", "CPU", "CUDA", "MPS"])
    ap.add_argument("--reaction-strength", type=float, default=None,
                    help="the panel's Reaction strength (default: the model's)")
    args = ap.parse_args(argv)
    json_out = None
    if args.json:  # Blender prints operator reports on fd 1: keep stdout for the JSON alone
        sys.stdout.flush()
        json_out = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("remos_blender", default_set=True, handle_error=None)
    import rigs  # after enabling: importing the add-on first would make enable() reload it
    from remos_blender import jobs, model_bridge
    scene = bpy.context.scene
    frames = int(round(args.seconds * 30))
    scene.render.fps, scene.frame_start, scene.frame_end = 30, 1, frames
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, range(1, frames + 1))
    s = scene.remos
    s.actor = actor
    bpy.ops.remos.create_reactor()
    ckpt = _checkpoint(args.checkpoint)
    s.checkpoint, s.device = str(ckpt), args.device
    if args.quality is not None:
        s.quality = args.quality
    if args.steps is not None:
        s.steps = args.steps
    if args.reaction_strength is not None:
        s.reaction_from_model, s.reaction_strength = False, args.reaction_strength
    if args.threads:
        bpy.context.preferences.addons["remos_blender"].preferences.cpu_threads = args.threads

    t0 = time.perf_counter()
    model_bridge.load_model(ckpt, "cpu" if args.device == "CPU" else args.device.lower())
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    t_read = time.perf_counter() - t0
    job = jobs.GenerationJob(plan).start()
    threads = job_threads()
    t0 = time.perf_counter()
    per_tick = []
    while True:
        before = job.steps_done
        done = job.tick()
        per_tick.append(job.steps_done - before)
        if done:
            break
    t_sample = time.perf_counter() - t0
    t0 = time.perf_counter()
    actions = job.finish(bpy.context)
    t_bake = time.perf_counter() - t0
    ticks = np.array(job.tick_seconds)
    label = f"{s.quality} ({job._run.sampling.sampler.config.method}-{job._run.sampling.sampler.steps_per_stage()})"
    strength = job._run.sampling.sampler.config.reaction_strength
    if args.json:
        sys.stdout.flush()
        print(json.dumps({
            "machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()], "bpy": bpy.app.version_string,
            "checkpoint": ckpt.name, "frames": frames, "sampler": label, "threads": threads,
            "reaction_strength": strength,
            "windows": len(job._run.sampling.starts), "denoising_steps": job.steps_done,
            "load_s": t_load, "read_s": t_read, "sample_s": t_sample, "bake_s": t_bake,
            "button_to_keys_s": t_read + t_sample + t_bake,
            "tick_median_s": float(np.median(ticks)), "tick_p95_s": float(np.percentile(ticks, 95)),
            "tick_max_s": float(ticks.max())}, indent=2), file=json_out, flush=True)
        return

    print(f"machine: {platform.processor() or platform.machine()}, bpy {bpy.app.version_string}, "
          f"checkpoint {ckpt.name} ({model_bridge.cached_model_info(ckpt)})")
    print(f"clip: {frames} frames at 30 fps, {label}, reaction strength {strength:g}, {threads} threads, "
          f"{job.steps_done} denoising steps "
          f"({job._run.total} planned over {len(job._run.sampling.starts)} windows)")
    print("| stage | seconds |\n|---|---|")
    print(f"| load checkpoint (once, cached) | {t_load:.2f} |")
    print(f"| read actor + constraints | {t_read:.2f} |")
    print(f"| sampling ({len(ticks)} ticks) | {t_sample:.2f} |")
    print(f"| bake ({len(actions)} action) | {t_bake:.2f} |")
    print(f"| button-to-keys (read + sample + bake) | {t_read + t_sample + t_bake:.2f} |")
    print(f"tick seconds: median {np.median(ticks):.3f}, p95 {np.percentile(ticks, 95):.3f}, "
          f"max {ticks.max():.3f}; steps per tick: median {int(np.median(per_tick))}, "
          f"max {max(per_tick)}")


if __name__ == "__main__":
    main()
