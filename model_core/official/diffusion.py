"""The release's diffusion (SPEC.md §6): linear schedule, fixed-small posterior, arm guidance, loop.

`OfficialSchedule` keeps every coefficient in float64 and casts it to the sample's dtype when
it is used, as the release does. `official_sample_loop` is the authors' ancestral loop with its
random-number order (x_T = randn(shape), then one randn per step, the whole batch at once),
seeded from a `torch.Generator` instead of the clock. `arm_guidance` is the release's spatial
guidance, applied to the sample after each body step.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import torch

from .networks import BODY_JOINTS

# body joints (release order) pulled toward the same-index actor joint, and the contact
# columns that switch them on: RightArm/ForeArm/Hand by flags 0|1, the left ones by 2|3
RIGHT_ARM = (16, 17, 18)
LEFT_ARM = (20, 21, 22)
GUIDANCE_SCALE = 1e-3


class OfficialSchedule:
    """betas = linspace(0.1/T, 10/T, T) (2e-4..2e-2 at T = 500) and the fixed-small posterior."""

    def __init__(self, steps: int = 500):
        if steps < 2:
            raise ValueError("the official schedule needs at least 2 steps")
        self.num_steps = steps
        scale = 1000.0 / steps
        self.betas = torch.linspace(scale * 1e-4, scale * 1e-2, steps, dtype=torch.float64)
        alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(alphas, dim=0)
        prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod[:-1]])
        self.posterior_variance = self.betas * (1.0 - prev) / (1.0 - self.alphas_cumprod)
        self.posterior_log_variance_clipped = torch.log(
            torch.cat([self.posterior_variance[1:2], self.posterior_variance[1:]]))
        self.posterior_mean_coef1 = self.betas * prev.sqrt() / (1.0 - self.alphas_cumprod)
        self.posterior_mean_coef2 = (1.0 - prev) * alphas.sqrt() / (1.0 - self.alphas_cumprod)

    @staticmethod
    def _at(arr: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """arr[t] cast to like's dtype, shaped to broadcast over like (B, ...)."""
        out = arr.to(like.device)[t].to(like.dtype)
        return out.reshape(-1, *([1] * (like.dim() - 1))).expand_as(like)

    def p_mean_variance(self, x0_hat: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor):
        """(posterior mean, log variance), both shaped like x_t, for the predicted x0."""
        mean = self._at(self.posterior_mean_coef1, t, x_t) * x0_hat + self._at(self.posterior_mean_coef2, t, x_t) * x_t
        return mean, self._at(self.posterior_log_variance_clipped, t, x_t)

    def p_sample(self, x0_hat: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_{t-1} = mean + [t != 0] exp(logvar / 2) noise."""
        mean, log_var = self.p_mean_variance(x0_hat, x_t, t)
        nonzero = (t != 0).to(x_t.dtype).reshape(-1, *([1] * (x_t.dim() - 1)))
        return mean + nonzero * torch.exp(0.5 * log_var) * noise


def arm_mask(contacts: torch.Tensor) -> torch.Tensor:
    """(B, T, 4) contact flags -> (B, T, 27) guidance weights (release index arithmetic)."""
    right = ((contacts[..., 0] == 1) | (contacts[..., 1] == 1)).to(contacts.dtype)
    left = ((contacts[..., 2] == 1) | (contacts[..., 3] == 1)).to(contacts.dtype)
    mask = torch.zeros(contacts.shape[:-1] + (BODY_JOINTS,), dtype=contacts.dtype, device=contacts.device)
    mask[..., list(RIGHT_ARM)] = right[..., None]
    mask[..., list(LEFT_ARM)] = left[..., None]
    return mask


def guidance_value(x: torch.Tensor, actor: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """G = mean over (B, T, 27) of |x_j - actor_j| * mask_j (the same joint index of the actor)."""
    return (torch.linalg.vector_norm(x - actor, dim=-1) * arm_mask(contacts)).mean()


def arm_guidance(x: torch.Tensor, actor: torch.Tensor, contacts: torch.Tensor,
                 scale: float = GUIDANCE_SCALE) -> torch.Tensor:
    """x - scale * dG/dx: the release's update of the body sample after a step."""
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(guidance_value(xg, actor, contacts), xg)
    return x - scale * grad


@dataclass(frozen=True)
class ChainStep:
    """One step of the loop: its t, the p_sample output (before guidance) and the x0 prediction."""

    t: int
    sample: torch.Tensor
    pred_xstart: torch.Tensor


def official_sample_loop(denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], shape: tuple[int, ...],
                         schedule: OfficialSchedule, generator: torch.Generator,
                         guide: Callable[[torch.Tensor], torch.Tensor] | None = None,
                         device: str | torch.device = "cpu") -> Iterator[ChainStep]:
    """The release's p_sample_loop_progressive with a given generator in place of the clock seed.

    denoise(x_t, t (B,)) -> x0 prediction; guide(sample) -> guided sample (the body's arm
    guidance; None for the hands). The last ChainStep's sample is the result.
    """
    x = torch.randn(shape, generator=generator, device=device)
    for i in range(schedule.num_steps - 1, -1, -1):
        t = torch.full((shape[0],), i, dtype=torch.long, device=device)
        x0 = denoise(x, t)
        noise = torch.randn(shape, generator=generator, device=device)
        sample = schedule.p_sample(x0, x, t, noise)
        yield ChainStep(i, sample, x0)
        x = guide(sample) if guide is not None else sample
