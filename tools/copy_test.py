"""Can a checkpoint's body denoiser keep a real motion it is handed? (the "copy test")

    python tools/copy_test.py CHECKPOINT [--windows 48] [--steps 0,5,25,100,300]

Takes held-out single-person windows (the checkpoint's `data.solo_holdout` trials, so it needs
../shared/data), noises each to step t and lets the body stage denoise it without an actor
("no actor" memory), two ways:

- one call: the network's x0 estimate from x_t. Its error against the clean window, in the
  network's standardized space, is printed next to the noise already in x_t: where the estimate
  is worse than its input, every sample ends worse than the last step it was given (at t = 0
  the input IS the clean window);
- DDIM from t down to 0 (about one step per 10 t, SDEdit-style): the result's mean joint
  distance from the clean window, its root speed and its foot sliding against the real
  window's (`prior_eval`'s contact rule). A denoiser that can hold a gait keeps the real root speed and the real sliding at
  small t.

The "input slide" column is the foot sliding of x_t / sqrt(abar_t) itself: the real walk with
step t's noise still in it. At t = 0 (the schedule's smallest noise) it is the floor a sampler
reaches if its last estimate removes none of that noise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model_core.research import metrics as M  # noqa: E402
from model_core.research import prior_eval as P  # noqa: E402
from model_core.checkpoint import load_checkpoint  # noqa: E402
from model_core.diffusion import DDIMScheduler  # noqa: E402
from model_core.motion.dataset import solo_datasets  # noqa: E402


def foot_slide(model, body: torch.Tensor) -> float:
    """Foot sliding (mm/frame) of (B, N, J, 3) windows, prior_eval's contact rule."""
    feet = body[:, :, [int(f) for f in model.feet]].numpy()
    return M.foot_sliding(feet, height_threshold=P.FOOT_HEIGHT, speed_threshold=P.FOOT_SPEED).value


def root_speed(model, body: torch.Tensor) -> float:
    """Mean one-frame root step on the floor plane (mm/frame)."""
    root = body[:, :, model.skeleton.body_root][..., [0, 2]]
    return float(root.diff(dim=1).norm(dim=-1).mean() * 1000)


@torch.no_grad()
def ddim_from(model, x_t: torch.Tensor, t0: int, memory) -> torch.Tensor:
    """Standardized x0 after the sampler's deterministic DDIM from step t0 to 0 (one step per ~10 t)."""
    net, sched = model.stage_network("body"), DDIMScheduler(model.schedule)
    sched.timesteps = sorted({int(round(v)) for v in np.linspace(t0, 0, max(2, t0 // 10 + 1))}, reverse=True)
    x = x_t
    for t in sched.timesteps:
        pred = net.denoise(x, torch.full((x.shape[0],), t, dtype=torch.long), memory)
        x, x0 = sched.step(pred, t, x)
    return x0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--windows", type=int, default=48)
    p.add_argument("--steps", default="0,5,25,100,300")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    model = load_checkpoint(args.checkpoint).eval()
    _, val = solo_datasets(model.config.data, model.skeleton)
    pick = np.random.default_rng(args.seed).choice(len(val), min(args.windows, len(val)), replace=False)
    real = torch.stack([torch.as_tensor(val[int(i)]["reactor_body"]) for i in pick]).float()
    x0 = model.standardize("body", real)
    memory = model.null_memory("body", real.shape[0], real.shape[1])
    net = model.stage_network("body")
    print(f"{args.checkpoint}: {len(pick)} held-out single-person windows; real root speed "
          f"{root_speed(model, real):.1f} mm/frame, foot sliding {foot_slide(model, real):.2f} mm/frame")
    print("| t | input mse | input slide (mm/frame) | one-call x0 mse | DDIM to 0: joint error (mm) | root speed (mm/frame) | "
          "foot sliding (mm/frame) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    gen = torch.Generator().manual_seed(args.seed + 1)
    noise = torch.randn(x0.shape, generator=gen)
    with torch.no_grad():
        for t in [int(s) for s in args.steps.split(",")]:
            x_t = model.schedule.add_noise(x0, noise, t)
            noisy_std = x_t / model.schedule.alpha_bar(t) ** 0.5
            one = net.denoise(x_t, torch.full((x0.shape[0],), t, dtype=torch.long), memory)
            out = model.unstandardize("body", ddim_from(model, x_t, t, memory))
            noisy = model.unstandardize("body", noisy_std)
            print(f"| {t} | {float(((noisy_std - x0) ** 2).mean()):.4f} | {foot_slide(model, noisy):.2f} | "
                  f"{float(((one - x0) ** 2).mean()):.4f} | "
                  f"{float((out - real).norm(dim=-1).mean() * 1000):.0f} | {root_speed(model, out):.1f} | "
                  f"{foot_slide(model, out):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
