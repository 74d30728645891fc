import math

import pytest
import torch

from model_core.config import DiffusionConfig
from model_core.diffusion import DDIMScheduler, DDPMScheduler, NoiseSchedule, make_scheduler


@pytest.fixture
def schedule():
    return NoiseSchedule(DiffusionConfig())


def test_linear_schedule_closed_form(schedule):
    b = schedule.betas
    assert len(b) == 500
    assert math.isclose(float(b[0]), 2e-4) and math.isclose(float(b[-1]), 0.02)
    assert math.isclose(float(b[250] - b[249]), (0.02 - 2e-4) / 499, rel_tol=1e-9)
    expected = math.prod(1 - float(x) for x in b[:101])
    assert math.isclose(schedule.alpha_bar(100), expected, rel_tol=1e-9)
    assert schedule.alpha_bar(-1) == 1.0


def test_add_noise_matches_formula(schedule):
    x0, eps = torch.randn(2, 5, 3), torch.randn(2, 5, 3)
    t = torch.tensor([0, 499])
    xt = schedule.add_noise(x0, eps, t)
    for i, ti in enumerate(t.tolist()):
        ab = schedule.alpha_bar(ti)
        torch.testing.assert_close(xt[i], math.sqrt(ab) * x0[i] + math.sqrt(1 - ab) * eps[i])


def test_ddim_with_all_steps_and_eta_one_is_the_ddpm_posterior(schedule):
    ddpm, ddim = DDPMScheduler(schedule), DDIMScheduler(schedule, eta=1.0)
    ddpm.set_timesteps()
    ddim.set_timesteps(500)
    assert ddim.timesteps == ddpm.timesteps
    x0, xt = torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    for t in (499, 250, 10, 1):
        mean, var = ddpm.posterior(x0, t, xt)
        abar_t, abar_p = schedule.alpha_bar(t), schedule.alpha_bar(t - 1)
        sigma2 = (1 - abar_p) / (1 - abar_t) * (1 - abar_t / abar_p)
        eps = (xt - math.sqrt(abar_t) * x0) / math.sqrt(1 - abar_t)
        ddim_mean = math.sqrt(abar_p) * x0 + math.sqrt(1 - abar_p - sigma2) * eps
        torch.testing.assert_close(ddim_mean, mean, rtol=1e-9, atol=1e-9)
        assert math.isclose(sigma2, var, rel_tol=1e-9)


def test_ddim_deterministic_step_and_last_step_returns_x0(schedule):
    s = make_scheduler("ddim", schedule, 10)
    assert len(s.timesteps) == 10 and s.timesteps[0] == 499 and s.timesteps[-1] == 0
    x0, xt = torch.randn(3, 3), torch.randn(3, 3)
    a, _ = s.step(x0, 499, xt)
    b, _ = s.step(x0, 499, xt)
    torch.testing.assert_close(a, b)
    last, _ = s.step(x0, 0, xt)
    torch.testing.assert_close(last, x0)


def test_ddpm_refuses_a_step_count_and_ddim_range_is_checked(schedule):
    with pytest.raises(ValueError, match="DDIM"):
        DDPMScheduler(schedule).set_timesteps(50)
    with pytest.raises(ValueError, match="between 1 and 500"):
        DDIMScheduler(schedule).set_timesteps(501)
