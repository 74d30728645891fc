"""Fast sampling: per-window caching is exact, DPM-Solver++ works through the whole sampler,
bfloat16 autocast stays close to float32."""
import dataclasses
import warnings

import numpy as np
import pytest
import torch

from model_core.research.bench import rest_pose
from model_core.config import ModelConfig, load_config
from model_core.model import ReMoS
from model_core.networks import ActorMemory, DecoderLayer
from model_core.sampler import Constraints, ReactionSampler
from model_core.skeleton import preset

SKEL = preset("cmu")


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ReMoS.from_config(load_config("cpu"), SKEL, window=16)


@pytest.fixture(scope="module")
def actor():
    rng = np.random.default_rng(0)
    return rest_pose(SKEL)[None] + 0.02 * rng.normal(size=(28, SKEL.num_joints, 3))


@pytest.fixture(scope="module")
def targets():
    rng = np.random.default_rng(1)
    return rest_pose(SKEL) + np.array([0.0, 0.0, 1.0]) + 0.05 * rng.normal(size=(28, SKEL.num_joints, 3))


def run(model, actor, constraints=None, variations=2, seed=3, **over):
    cfg = dataclasses.replace(model.config.sampler, steps=over.pop("steps", 6), **over)
    return ReactionSampler(model, cfg, device="cpu").run(actor, constraints, variations, seed).run_to_end()


@pytest.mark.parametrize("method", ["ddim", "dpmpp2m"])
def test_caching_on_and_off_agree(model, actor, targets, method):
    """Two windows, both stages (H-XA masks, body context), guidance, pins, two variations."""
    pins = Constraints.pins([SKEL.index("LeftHand")], targets)
    on = run(model, actor, pins, method=method, cache=True, guidance=0.05, contact_threshold=10.0)
    off = run(model, actor, pins, method=method, cache=False, guidance=0.05, contact_threshold=10.0)
    assert np.abs(on - off).max() <= 1e-5
    assert np.abs(on[0] - on[1]).mean() > 1e-3          # not a trivially constant output


@pytest.fixture(scope="module")
def guided():
    """A `cpu` model with a learned "no actor" memory (classifier-free guidance on the actor)."""
    cfg = load_config("cpu")
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, null_actor=True))
    torch.manual_seed(0)
    m = ReMoS.from_config(cfg, SKEL, window=16)
    with torch.no_grad():
        for null in m.null_actor.values():           # far from its small initial values
            null.normal_(0.0, 0.5)
    return m


def test_caching_on_and_off_agree_under_reaction_strength(guided, actor, targets):
    """Classifier-free guidance on the actor: the "no actor" pass is cached beside the actor's."""
    pins = Constraints.pins([SKEL.index("LeftHand")], targets)
    over = dict(method="dpmpp2m", reaction_strength=0.5, hand_reaction_strength=0.7, contact_threshold=10.0)
    on = run(guided, actor, pins, cache=True, **over)
    off = run(guided, actor, pins, cache=False, **over)
    assert np.abs(on - off).max() <= 1e-5
    plain = run(guided, actor, pins, cache=True, **dict(over, reaction_strength=1.0, hand_reaction_strength=1.0))
    assert np.abs(on - plain).mean() > 1e-3           # the guidance acts: the test reaches the null pass


def test_the_no_actor_keys_and_values_are_made_once_per_window_not_per_step(guided, actor, monkeypatch):
    calls = []
    original = DecoderLayer.memory_kv
    monkeypatch.setattr(DecoderLayer, "memory_kv", lambda self, m: calls.append(1) or original(self, m))

    def count(steps, cache):
        calls.clear()
        run(guided, actor, steps=steps, cache=cache, method="ddim", reaction_strength=0.5)
        return len(calls)
    # two stages x two decoder layers x (the actor's memory + the "no actor" memory), per batch
    assert count(2, True) == count(6, True) == 8
    assert count(6, False) > count(2, False) > 8      # uncached: every step projects them again


@pytest.mark.parametrize("cross,self_attention", [("cost", "full"), ("spatial_temporal", "full"),
                                                  ("spatial_temporal", "spatial_temporal")])
def test_cached_memory_denoises_like_the_bare_tensor(cross, self_attention):
    cfg = dataclasses.replace(load_config("cpu"), model=ModelConfig(d_model=32, decoder_layers=2, encoder_layers=1,
                                                                    heads=4, ffn=64, dropout=0.0,
                                                                    cross_attention=cross,
                                                                    self_attention=self_attention))
    torch.manual_seed(0)
    m = ReMoS.from_config(cfg, SKEL, window=6).eval()
    net, s = m.hand, SKEL
    a, x = torch.randn(2, 6, s.num_hand, 3), torch.randn(2, 6, s.num_hand, 3)
    ctx, qm = torch.randn(2, 6, s.num_body * 3), (torch.rand(2, 6, s.num_hand) > 0.5).float()
    with torch.no_grad():
        memory = net.encode_actor(a)
        assert isinstance(memory, ActorMemory) and len(memory.cross_kv) == 2
        for t in (499, 10, 499):           # the second 499 comes from the timestep cache
            cached = net.denoise(x, torch.full((2,), t), memory, ctx, qm, 1 - qm)
            bare = net.denoise(x, torch.full((2,), t), memory.tokens, ctx, qm, 1 - qm)
            torch.testing.assert_close(cached, bare, rtol=0, atol=1e-5)


def test_a_memory_indexed_by_batch_items_denoises_like_those_items_encoded_alone():
    torch.manual_seed(0)
    m = ReMoS.from_config(load_config("cpu"), SKEL, window=6).eval()
    net = m.body
    a, x = torch.randn(3, 6, SKEL.num_body, 3), torch.randn(2, 6, SKEL.num_body, 3)
    pick = torch.tensor([2, 0])
    with torch.no_grad():
        sub = net.encode_actor(a)[pick]
        assert sub.tokens.shape[0] == 2 and sub.cross_kv[0][0].shape[0] == 2
        alone = net.encode_actor(a[pick])
        t = torch.tensor([50, 50])
        torch.testing.assert_close(net.denoise(x, t, sub), net.denoise(x, t, alone), rtol=0, atol=1e-5)
        one = net.encode_actor(a)[1]
        torch.testing.assert_close(net.denoise(x[:1], t[:1], one), net.denoise(x[:1], t[:1], net.encode_actor(a[1:2])),
                                   rtol=0, atol=1e-5)


def test_changed_weights_are_never_served_from_a_cache():
    torch.manual_seed(0)
    m = ReMoS.from_config(load_config("cpu"), SKEL, window=6).eval()
    net = m.body
    a, x, t = torch.randn(1, 6, SKEL.num_body, 3), torch.randn(1, 6, SKEL.num_body, 3), torch.tensor([100])
    with torch.no_grad():
        before = net.denoise(x, t, net.encode_actor(a))
        net.denoise(x, t, net.encode_actor(a, precision="bfloat16"))      # builds the bf16 copy
        net.time_mlp[2].weight.mul_(3.0)             # in place, like an optimizer step
        net.layers[0].time.bias.add_(0.5)
        net.layers[1].ffn[0].weight.mul_(2.0)
        after = net.denoise(x, t, net.encode_actor(a))
        fresh = net.denoise(x, t, net.encode_actor(a, cache=False))
        after_bf16 = net.denoise(x, t, net.encode_actor(a, precision="bfloat16"))
    assert (after - before).abs().max() > 1e-3
    torch.testing.assert_close(after, fresh, rtol=0, atol=1e-5)
    # the bf16 decoder copy follows the new weights too (a stale copy would sit near `before`)
    assert (after_bf16 - after).abs().mean() < 0.1 * (after - before).abs().mean()


def test_dpm_solver_meets_pins_and_keys_exactly_over_windows(model, actor, targets):
    pins = Constraints.pins([SKEL.index("LeftHand"), SKEL.index("RightHandIndex1End")], targets)
    both = pins.merged(Constraints.keyframes([0, 13, 27], targets))
    out = run(model, actor, both, method="dpmpp2m", steps=5, guidance=0.05, contact_threshold=10.0)
    err = np.linalg.norm(out[:, both.mask] - targets[both.mask], axis=-1)
    assert err.max() < 1e-4, err.max()
    free = ~both.mask
    assert np.linalg.norm(out[:, free] - targets[free], axis=-1).mean() > 1e-2


def test_dpm_solver_variations_are_reusable_seeds_and_cancel_is_clean(model, actor):
    batch = run(model, actor[:16], variations=3, seed=10, method="dpmpp2m")
    assert np.abs(batch[0] - batch[1]).mean() > 1e-3
    single = run(model, actor[:16], variations=1, seed=11, method="dpmpp2m")
    np.testing.assert_allclose(single[0], batch[1], atol=1e-4)
    cfg = dataclasses.replace(model.config.sampler, method="dpmpp2m", steps=6)
    sampler = ReactionSampler(model, cfg, device="cpu")
    cancelled = sampler.run(actor[:16], variations=3, seed=10)
    for _ in range(4):
        next(cancelled)
    cancelled.close()
    assert cancelled.result is None
    again = sampler.run(actor[:16], variations=3, seed=10).run_to_end()
    np.testing.assert_array_equal(again, batch)


@pytest.mark.filterwarnings("ignore:sampler.precision = 'bfloat16'")
def test_bfloat16_stays_close_to_float32_and_keeps_pins(model, actor, targets):
    pins = Constraints.pins([SKEL.index("LeftHand")], targets[:16])
    f32 = run(model, actor[:16], pins, method="dpmpp2m")
    bf16 = run(model, actor[:16], pins, method="dpmpp2m", precision="bfloat16")
    assert np.isfinite(bf16).all()
    err = np.linalg.norm(bf16[:, pins.mask] - targets[:16][pins.mask], axis=-1)
    assert err.max() < 1e-4
    spread = np.linalg.norm(f32 - f32.mean(axis=(0, 1, 2)), axis=-1).mean()
    assert np.linalg.norm(bf16 - f32, axis=-1).mean() < 0.05 * spread


def test_bfloat16_without_bfloat16_units_warns_that_it_is_slower(model, monkeypatch):
    """On an AVX2 CPU bf16 autocast ran the `cpu` config 2.6x and `paper` 4.6x slower than fp32."""
    import model_core.sampler as sampler_module

    bf16 = dataclasses.replace(model.config.sampler, precision="bfloat16")
    monkeypatch.setattr(sampler_module, "native_bfloat16", lambda device: False)
    with pytest.warns(RuntimeWarning, match="set precision = 'float32'"):
        ReactionSampler(model, bf16, device="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ReactionSampler(model, model.config.sampler, device="cpu")      # float32: nothing to say
        monkeypatch.setattr(sampler_module, "native_bfloat16", lambda device: True)
        ReactionSampler(model, bf16, device="cpu")
