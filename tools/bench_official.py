"""Seconds per denoising step of the release-size official networks (random weights), batch 1.

    PYTHONPATH=. python tools/bench_official.py [--device cpu|cuda] [--steps 10]
"""
from __future__ import annotations

import argparse
import time

import torch

from model_core.official.networks import OfficialDenoiser, OfficialNetSpec


def step_seconds(kind: str, device: str, steps: int) -> float:
    """Mean wall time of one decoder pass (the per-step cost; the actor is encoded once)."""
    net = OfficialDenoiser(OfficialNetSpec(kind)).to(device).eval()
    frames = net.spec.num_frames
    if kind == "body":
        x, actor, flags = torch.randn(1, frames, 27, 3), torch.randn(1, frames, 27, 3), None
    else:
        x, flags = torch.randn(1, frames, 66), torch.ones(1, frames, 4)
        actor = torch.cat([torch.randn(1, frames, 66), flags], dim=-1)
        flags = flags.to(device)
    x, actor, t = x.to(device), actor.to(device), torch.tensor([250], device=device)
    with torch.no_grad():
        tokens = net.encode_actor(actor)
        net.decode(x, t, tokens, flags)
        if device == "cuda":
            torch.cuda.synchronize()
        started = time.perf_counter()
        for _ in range(steps):
            net.decode(x, t, tokens, flags)
        if device == "cuda":
            torch.cuda.synchronize()
    return (time.perf_counter() - started) / steps


def main() -> None:
    """Print a small table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--steps", type=int, default=10)
    args = p.parse_args()
    print(f"| network | device ({torch.get_num_threads()} CPU threads) | s/step | DDPM-500 s/window |")
    print("|---|---|---:|---:|")
    for kind in ("body", "hand"):
        s = step_seconds(kind, args.device, args.steps)
        print(f"| {kind} | {args.device} | {s:.3f} | {500 * s:.0f} |")


if __name__ == "__main__":
    main()
