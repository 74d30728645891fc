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


SCHEDULERS = [("ddpm", 500), ("ddim", 10), ("ddim", 50), ("dpmpp2m", 10), ("dpmpp2m", 25)]


@pytest.mark.parametrize("method,steps", SCHEDULERS, ids=[f"{m}-{n}" for m, n in SCHEDULERS])
class TestEveryScheduler:
    """The interface contract every scheduler meets (the sampler drives any of them)."""

    def test_timesteps_run_from_T_minus_1_down_to_0(self, schedule, method, steps):
        s = make_scheduler(method, schedule, steps)
        ts = s.timesteps
        assert ts[0] == schedule.num_steps - 1 and ts[-1] == 0 and len(ts) == steps
        assert all(a > b for a, b in zip(ts, ts[1:]))
        assert s.previous(ts[0]) == ts[1] and s.previous(0) == -1

    def test_add_noise_is_the_forward_process_and_minus_one_is_clean(self, schedule, method, steps):
        s = make_scheduler(method, schedule, steps)
        x0, eps = torch.randn(2, 4, 3), torch.randn(2, 4, 3)
        torch.testing.assert_close(s.add_noise(x0, eps, 300), schedule.add_noise(x0, eps, 300))
        assert s.add_noise(x0, eps, -1) is x0

    def test_last_step_returns_x0_and_shapes_hold(self, schedule, method, steps):
        s = make_scheduler(method, schedule, steps)
        x = torch.randn(2, 5, 3)
        g = torch.Generator().manual_seed(0)
        for t in s.timesteps:
            x0 = 0.5 * x
            prev, pred = s.step(x0, t, x, generator=g)
            assert prev.shape == x.shape and pred is x0
            x = prev
        torch.testing.assert_close(x, pred)

    def test_an_exact_x0_keeps_the_sample_on_its_forward_trajectory(self, schedule, method, steps):
        """With the true x0 the deterministic samplers stay at sqrt(abar) x0 + sqrt(1-abar) eps
        on every step and land on x0; DDPM lands on x0 with its ancestral noise in between."""
        s = make_scheduler(method, schedule, steps)
        x0, eps = torch.randn(3, 7, 3, dtype=torch.float64), torch.randn(3, 7, 3, dtype=torch.float64)
        x = s.add_noise(x0, eps, s.timesteps[0])
        g = torch.Generator().manual_seed(1)
        for t in s.timesteps:
            x, _ = s.step(x0, t, x, generator=g)
            t_next = s.previous(t)
            if not s.stochastic and t_next >= 0:
                torch.testing.assert_close(x, s.add_noise(x0, eps, t_next), rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(x, x0)

    def test_same_generator_same_result(self, schedule, method, steps):
        outs = []
        for _ in range(2):
            s = make_scheduler(method, schedule, steps)
            x, g = torch.randn(2, 3, generator=torch.Generator().manual_seed(5)), torch.Generator().manual_seed(9)
            for t in s.timesteps[:4]:
                x, _ = s.step(torch.tanh(x), t, x, generator=g)
            outs.append(x)
        torch.testing.assert_close(outs[0], outs[1])


def _gaussian_x0(schedule, mu, var):
    """The exact E[x0 | x_t] for 1-D data x0 ~ N(mu, var) (the ideal x0-predicting network)."""
    def predict(x, t):
        a = math.sqrt(schedule.alpha_bar(t))
        return mu + a * var / (a * a * var + 1 - schedule.alpha_bar(t)) * (x - a * mu)
    return predict


def _ode_sample(schedule, method, steps, predict, x_T):
    s = make_scheduler(method, schedule, steps)
    x = x_T
    for t in s.timesteps:
        x, _ = s.step(predict(x, t), t, x)
    return x


@pytest.mark.parametrize("var", [0.05, 1.0])
def test_dpm_solver_pp_2m_is_closer_to_the_ode_solution_than_ddim_at_equal_steps(schedule, var):
    """Both integrate the probability-flow ODE of Gaussian data, whose exact solution keeps each
    sample's quantile; the second-order solver's error is far below DDIM's at equal steps
    and shrinks with more steps."""
    mu = 0.7
    predict = _gaussian_x0(schedule, mu, var)
    x_T = torch.linspace(-2.5, 2.5, 41, dtype=torch.float64)
    abar = schedule.alpha_bar(schedule.num_steps - 1)
    ref = mu + math.sqrt(var) * (x_T - math.sqrt(abar) * mu) / math.sqrt(abar * var + 1 - abar)
    errs = {}
    for method in ("ddim", "dpmpp2m"):
        for n in (5, 10, 20):
            errs[method, n] = float((_ode_sample(schedule, method, n, predict, x_T) - ref).abs().max())
    for n in (5, 10, 20):
        assert errs["dpmpp2m", n] < 0.25 * errs["ddim", n], errs
    assert errs["dpmpp2m", 20] < errs["dpmpp2m", 10] < errs["dpmpp2m", 5]


def test_dpm_solver_pp_refuses_per_sample_calls_and_unknown_methods(schedule):
    s = make_scheduler("dpmpp2m", schedule, 10)
    x = torch.randn(2, 3)
    s.step(x, s.timesteps[0], x)
    with pytest.raises(RuntimeError, match="once per timestep"):
        s.step(x, s.timesteps[0], x)          # a second slice of the same step
    s.set_timesteps(10)                       # a new run starts clean
    s.step(x, s.timesteps[0], x)
    with pytest.raises(ValueError, match="dpmpp2m"):
        make_scheduler("euler", schedule, 10)
