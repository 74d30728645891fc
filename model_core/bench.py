"""Sampling benchmark: python -m model_core bench [--configs cpu,paper] [--json] [--full].

Prints parameters per stage, seconds per window (body + hands) for DDPM-500 and DDIM with
50/20/10 steps, and peak memory, for random-weight models (speed does not depend on the
weights). The paper config's DDPM-500 on a CPU takes minutes, so by default it is timed
over its first steps and extrapolated (marked so); `--full` runs it to the end.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import numpy as np
import torch

from .config import load_config
from .model import ReMoS
from .sampler import ReactionSampler, resolve_device
from .skeleton import preset

SKELETON_FOR = {"paper": "remocap", "cpu": "cmu"}


def _reset_peak() -> None:
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _peak_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated() / 2 ** 20
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rest_pose(skeleton) -> np.ndarray:
    """A plausible upright rest pose (only the sampler's speed is measured)."""
    rng = np.random.default_rng(0)
    pos = np.zeros((skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):
        pos[j] = (pos[p] if p >= 0 else np.array([0.0, 1.0, 0.0])) + rng.normal(scale=0.08, size=3)
    for name, x in ((skeleton.left_hip, 0.1), (skeleton.right_hip, -0.1),
                    (skeleton.left_shoulder, 0.2), (skeleton.right_shoulder, -0.2)):
        pos[skeleton.index(name), 0] = x
    return pos


def time_sampling(model: ReMoS, method: str, steps: int, frames: int, device: str,
                  max_steps: int | None = None) -> dict:
    """Seconds to sample one window of `frames` (body + hands).

    With max_steps below the run's step count, a DDIM run of max_steps steps is timed and
    scaled (each step costs one network call per stage whatever the scheduler).
    """
    cfg = dataclasses.replace(model.config.sampler, method=method, steps=steps)
    per_stage = ReactionSampler(model, cfg, device).steps_per_stage()
    scale = 1.0
    if max_steps and max_steps < per_stage:
        cfg, scale = dataclasses.replace(cfg, method="ddim", steps=max_steps), per_stage / max_steps
    sampler = ReactionSampler(model, cfg, device)
    actor = np.repeat(rest_pose(model.skeleton)[None], frames, axis=0)
    actor += np.random.default_rng(1).normal(scale=0.01, size=actor.shape)
    warm = ReactionSampler(model, dataclasses.replace(cfg, method="ddim", steps=2), device)
    warm.run(actor, seed=0).run_to_end()
    _reset_peak()
    start = time.perf_counter()
    sampler.run(actor, seed=0).run_to_end()
    if sampler.device.type == "cuda":
        torch.cuda.synchronize()
    seconds = (time.perf_counter() - start) * scale
    return {"seconds": seconds, "peak_mib": _peak_mib(sampler.device), "extrapolated": scale != 1.0}


def run_bench(configs: list[str], frames: int, device: str, full: bool) -> dict:
    """All measurements as a dict (the table and --json print this)."""
    torch.manual_seed(0)
    dev = resolve_device(device)
    result = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "device": str(dev), "threads": torch.get_num_threads(),
                          "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "gpu": torch.cuda.get_device_name() if dev.type == "cuda" else None},
              "frames": frames, "rows": []}
    for name in configs:
        config = load_config(name)
        skel = preset(SKELETON_FOR.get(name, config.data.skeleton))
        model = ReMoS.from_config(config, skel, window=frames)
        counts = model.parameter_counts()
        for method, steps in (("ddpm", 500), ("ddim", 50), ("ddim", 20), ("ddim", 10)):
            slow = name != "cpu" and method == "ddpm" and dev.type == "cpu" and not full
            m = time_sampling(model, method, steps, frames, device, max_steps=40 if slow else None)
            result["rows"].append({"config": name, "skeleton": skel.name, "body_params": counts["body"],
                                   "hand_params": counts["hand"], "sampler": f"{method.upper()}-{steps}",
                                   **m})
            print(f"  {name:6s} {method.upper()}-{steps:<3d} {m['seconds']:8.2f} s", file=sys.stderr, flush=True)
    return result


def format_table(result: dict) -> str:
    """Markdown table of a run_bench result."""
    mach = result["machine"]
    lines = [f"Sampling one {result['frames']}-frame window (body + hands), random weights; "
             f"device {mach['device']} ({mach['gpu'] or mach['cpu']}, {mach['threads']} threads), "
             f"torch {mach['torch']}.", "",
             "| config | skeleton | body params | hand params | sampler | s / window | peak MiB |",
             "|---|---|---:|---:|---|---:|---:|"]
    for r in result["rows"]:
        mark = " (extrapolated)" if r["extrapolated"] else ""
        lines.append(f"| {r['config']} | {r['skeleton']} | {r['body_params'] / 1e6:.2f}M | "
                     f"{r['hand_params'] / 1e6:.2f}M | {r['sampler']} | {r['seconds']:.2f}{mark} | "
                     f"{r['peak_mib']:.0f} |")
    speedups = []
    for cfg in dict.fromkeys(r["config"] for r in result["rows"]):
        rows = {r["sampler"]: r["seconds"] for r in result["rows"] if r["config"] == cfg}
        if "DDPM-500" in rows and "DDIM-50" in rows:
            speedups.append(f"{cfg}: DDIM-50 is {rows['DDPM-500'] / rows['DDIM-50']:.1f}x faster than DDPM-500")
    return "\n".join(lines + [""] + speedups)


def main(argv: list[str]) -> int:
    """CLI entry."""
    p = argparse.ArgumentParser(prog="python -m model_core bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default="cpu,paper", help="comma-separated config names")
    p.add_argument("--frames", type=int, default=50)
    p.add_argument("--device", default="auto")
    p.add_argument("--full", action="store_true", help="run the paper DDPM-500 to the end on CPU")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = p.parse_args(argv)
    result = run_bench([c.strip() for c in args.configs.split(",") if c.strip()], args.frames,
                       args.device, args.full)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0
