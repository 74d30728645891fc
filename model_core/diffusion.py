"""Noise schedule and schedulers for x0-predicting diffusion (DDPM, DDIM, DPM-Solver++ 2M).

Like diffusers' schedulers these own no weights and know nothing about motion: the whole
interface is `set_timesteps`, `step(model_output, t, sample) -> (prev_sample, x0)` and
`add_noise`. `model_output` is always the predicted clean sample x0 (the paper's choice).
A scheduler whose `stochastic` is False draws no noise, so one `step` call on the whole
batch equals per-sample calls; a multistep one (DPM-Solver++) must be called that way.
"""
from __future__ import annotations

import math

import torch

from .config import DiffusionConfig


class NoiseSchedule:
    """Betas and cumulative alphas of the forward process q(x_t | x_0)."""

    def __init__(self, config: DiffusionConfig):
        self.config = config
        T = config.steps
        if config.schedule == "linear":
            betas = torch.linspace(config.beta_start, config.beta_end, T, dtype=torch.float64)
        else:  # cosine (Nichol & Dhariwal), clipped like the original
            s = 0.008
            x = torch.linspace(0, T, T + 1, dtype=torch.float64)
            f = torch.cos(((x / T) + s) / (1 + s) * math.pi / 2) ** 2
            betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
        self.betas = betas
        self.alphas = 1.0 - betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)

    @property
    def num_steps(self) -> int:
        """T."""
        return self.config.steps

    def alpha_bar(self, t: int) -> float:
        """Cumulative alpha at integer step t; 1.0 for t < 0 (the clean sample)."""
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """q_sample: sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; t per batch item or scalar."""
        abar = self.alphas_cumprod.to(x0.device)[torch.as_tensor(t, device=x0.device)]
        abar = abar.to(x0.dtype).reshape(-1, *([1] * (x0.dim() - 1))) if abar.dim() else abar.to(x0.dtype)
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise


class _Scheduler:
    stochastic = True

    def __init__(self, schedule: NoiseSchedule):
        self.schedule = schedule
        self.timesteps: list[int] = []

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t) -> torch.Tensor:
        """Forward-noise x0 to step t (t = -1 returns x0)."""
        if isinstance(t, int) and t < 0:
            return x0
        return self.schedule.add_noise(x0, noise, t)

    def previous(self, t: int) -> int:
        """The step after t in this scheduler's sequence (-1 after the last)."""
        i = self.timesteps.index(t)
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1


class DDPMScheduler(_Scheduler):
    """Ancestral sampling through all T steps (reproduces the paper)."""

    def set_timesteps(self, num_steps: int | None = None) -> list[int]:
        """DDPM always uses every step; num_steps must be None or T."""
        T = self.schedule.num_steps
        if num_steps not in (None, T):
            raise ValueError(f"DDPM runs all {T} steps; use DDIM for {num_steps} steps")
        self.timesteps = list(range(T - 1, -1, -1))
        return self.timesteps

    def posterior(self, x0: torch.Tensor, t: int, sample: torch.Tensor) -> tuple[torch.Tensor, float]:
        """Mean and variance of q(x_{t-1} | x_t, x_0)."""
        s = self.schedule
        abar_t, abar_prev = s.alpha_bar(t), s.alpha_bar(t - 1)
        beta_t, alpha_t = float(s.betas[t]), float(s.alphas[t])
        c0 = math.sqrt(abar_prev) * beta_t / (1 - abar_t)
        ct = math.sqrt(alpha_t) * (1 - abar_prev) / (1 - abar_t)
        var = beta_t * (1 - abar_prev) / (1 - abar_t)
        return c0 * x0 + ct * sample, var

    def step(self, model_output: torch.Tensor, t: int, sample: torch.Tensor,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One ancestral step from x_t to x_{t-1} given the predicted x0."""
        if t == 0:
            return model_output, model_output
        mean, var = self.posterior(model_output, t, sample)
        noise = torch.randn(sample.shape, generator=generator, device=sample.device, dtype=sample.dtype)
        return mean + math.sqrt(var) * noise, model_output


class DDIMScheduler(_Scheduler):
    """DDIM (Song et al.) with any number of steps; eta=1 and all steps equals DDPM."""

    def __init__(self, schedule: NoiseSchedule, eta: float = 0.0):
        super().__init__(schedule)
        self.eta = eta

    @property
    def stochastic(self) -> bool:
        """DDIM draws noise only with eta > 0."""
        return self.eta > 0

    def set_timesteps(self, num_steps: int) -> list[int]:
        """Evenly spaced steps from T-1 down to 0."""
        self.timesteps = _even_timesteps(self.schedule.num_steps, num_steps, "DDIM")
        return self.timesteps

    def step(self, model_output: torch.Tensor, t: int, sample: torch.Tensor,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One DDIM step from x_t to the next scheduled step given the predicted x0."""
        t_prev = self.previous(t)
        abar_t, abar_prev = self.schedule.alpha_bar(t), self.schedule.alpha_bar(t_prev)
        x0 = model_output
        if t_prev < 0:
            return x0, x0
        eps = (sample - math.sqrt(abar_t) * x0) / math.sqrt(1 - abar_t)
        sigma = self.eta * math.sqrt((1 - abar_prev) / (1 - abar_t)) * math.sqrt(1 - abar_t / abar_prev)
        direction = math.sqrt(max(1 - abar_prev - sigma ** 2, 0.0)) * eps
        prev = math.sqrt(abar_prev) * x0 + direction
        if sigma > 0:
            prev = prev + sigma * torch.randn(sample.shape, generator=generator,
                                              device=sample.device, dtype=sample.dtype)
        return prev, x0


def _even_timesteps(T: int, num_steps: int, name: str) -> list[int]:
    if not 1 <= num_steps <= T:
        raise ValueError(f"{name} steps must be between 1 and {T}, got {num_steps}")
    steps = torch.linspace(T - 1, 0, num_steps).round().long().tolist()
    return list(dict.fromkeys(steps))


class DPMSolverPP2MScheduler(_Scheduler):
    """DPM-Solver++(2M) for x0 prediction (Lu et al. 2022, Alg. 2): deterministic, multistep.

    With lambda = log(alpha / sigma), alpha = sqrt(abar), sigma = sqrt(1 - abar) and
    h = lambda_next - lambda_t, each step is
        x_next = sigma_next / sigma_t * x_t - alpha_next * (exp(-h) - 1) * D,
    D = x0 on the first step, else (1 + 1/(2r)) x0 - 1/(2r) x0_prev with r = h_prev / h.
    The step into the clean sample returns the current x0. Timesteps are spaced uniformly
    in lambda (log-SNR, as the paper recommends; uniform-in-t steps put one huge lambda step
    at the end that the extrapolation amplifies), rounded to distinct integer steps; N steps
    cost N network calls.
    """

    stochastic = False

    def __init__(self, schedule: NoiseSchedule):
        super().__init__(schedule)
        self._last: tuple[int, torch.Tensor] | None = None   # (t, x0) of the previous step

    def set_timesteps(self, num_steps: int) -> list[int]:
        """Steps uniform in log-SNR from T-1 down to 0; forgets any previous run's history."""
        T = self.schedule.num_steps
        _even_timesteps(T, num_steps, "DPM-Solver++")            # the range check
        abar = self.schedule.alphas_cumprod
        lam = 0.5 * torch.log(abar / (1 - abar))                 # increasing as t falls
        targets = torch.linspace(float(lam[T - 1]), float(lam[0]), num_steps)
        picked = [int((lam - v).abs().argmin()) for v in targets]
        steps = [0] * num_steps
        for i in range(num_steps - 1, -1, -1):                   # distinct: push up from the end
            steps[i] = picked[i] if i == num_steps - 1 else max(picked[i], steps[i + 1] + 1)
        for i in range(num_steps):                               # and stay within T-1
            steps[i] = min(steps[i], T - 1 - i)
        self.timesteps = steps
        self._last = None
        return self.timesteps

    def _lambda(self, t: int) -> float:
        abar = self.schedule.alpha_bar(t)
        return 0.5 * math.log(abar / (1 - abar))

    def step(self, model_output: torch.Tensor, t: int, sample: torch.Tensor,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One multistep update from x_t to the next scheduled step given the predicted x0."""
        i = self.timesteps.index(t)
        t_prev = self.previous(t)
        x0 = model_output
        last, self._last = self._last, (t, x0)
        if last is not None and (i == 0 or last[0] != self.timesteps[i - 1]):
            raise RuntimeError("DPM-Solver++ is multistep: call step once per timestep, in order, "
                               "on the whole batch (set_timesteps starts a new run)")
        if t_prev < 0:
            return x0, x0
        abar_t, abar_next = self.schedule.alpha_bar(t), self.schedule.alpha_bar(t_prev)
        lam_t, lam_next = self._lambda(t), self._lambda(t_prev)
        h = lam_next - lam_t
        d = x0
        if last is not None:
            r = (lam_t - self._lambda(last[0])) / h
            d = (1 + 0.5 / r) * x0 - (0.5 / r) * last[1]
        ratio = math.sqrt((1 - abar_next) / (1 - abar_t))
        prev = ratio * sample - math.sqrt(abar_next) * math.expm1(-h) * d
        return prev, x0


SAMPLER_METHODS = ("ddpm", "ddim", "dpmpp2m")


def make_scheduler(method: str, schedule: NoiseSchedule, steps: int, eta: float = 0.0) -> _Scheduler:
    """A ready scheduler ('ddpm', 'ddim' or 'dpmpp2m') with its timesteps set."""
    if method == "ddpm":
        sched = DDPMScheduler(schedule)
        sched.set_timesteps(None)
    elif method == "ddim":
        sched = DDIMScheduler(schedule, eta=eta)
        sched.set_timesteps(steps)
    elif method == "dpmpp2m":
        sched = DPMSolverPP2MScheduler(schedule)
        sched.set_timesteps(steps)
    else:
        raise ValueError(f"unknown sampler method {method!r}; use one of {', '.join(SAMPLER_METHODS)}")
    return sched
