import dataclasses

import pytest
import torch

from model_core.config import load_config
from model_core.model import ReMoS, hand_token_masks, interaction_masks
from model_core.skeleton import preset


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ReMoS.from_config(load_config("cpu"), preset("cmu"), window=8).eval()


def test_paper_config_has_the_papers_parameter_count():
    m = ReMoS.from_config(load_config("paper"), preset("remocap"))
    total = sum(m.parameter_counts().values())
    assert abs(total - 17.4e6) / 17.4e6 < 0.25, total


def test_cost_xa_attends_over_all_frame_joint_tokens(model):
    s, n = model.skeleton, 8
    actor = torch.randn(1, n, s.num_body, 3)
    memory = model.body.encode_actor(actor).tokens
    assert memory.shape == (1, n * s.num_body, model.body.d_model)
    layer = model.body.layers[0]
    h = torch.randn(1, n * s.num_body, model.body.d_model)
    w = layer.cross_attn.weights(h, memory)
    assert w.shape == (1, 4, n * s.num_body, n * s.num_body)


def test_one_actor_joint_at_one_frame_reaches_every_reactor_token(model):
    s, n = model.skeleton, 8
    actor = torch.randn(1, n, s.num_body, 3)
    x = torch.randn(1, n, s.num_body, 3)
    t = torch.tensor([100])
    with torch.no_grad():
        base = model.body(x, t, actor)
        moved = actor.clone()
        moved[0, 3, s.body_names.index("RightHand")] += 0.5
        changed = model.body(x, t, moved)
    diff = (changed - base).abs().sum(-1)[0]          # (N, J_B)
    assert (diff > 1e-7).all(), "some reactor (frame, joint) outputs ignore the actor change"


def test_hxa_with_all_zero_masks_is_uniform_attention(model):
    s, n, d = model.skeleton, 8, model.hand.d_model
    attn = model.hand.layers[0].cross_attn
    q = torch.randn(1, n * s.num_hand, d)
    k = torch.randn(1, n * s.num_hand, d)
    zeros = torch.zeros(1, n * s.num_hand)
    w = attn.weights(q, k, zeros, zeros)
    torch.testing.assert_close(w, torch.full_like(w, 1.0 / (n * s.num_hand)))
    ones = torch.ones(1, n * s.num_hand)
    w1 = attn.weights(q, k, ones, ones)
    assert (w1 - 1.0 / (n * s.num_hand)).abs().max() > 1e-3
    # masking a reactor token's query makes only that row uniform (eq. 8)
    qm = ones.clone()
    qm[0, 5] = 0
    wm = attn.weights(q, k, qm, ones)
    torch.testing.assert_close(wm[0, :, 5], torch.full_like(wm[0, :, 5], 1.0 / (n * s.num_hand)))
    torch.testing.assert_close(wm[0, :, 4], w1[0, :, 4])


def test_interaction_masks_threshold_the_wrist_to_nearest_body_joint():
    s = preset("cmu")
    actor = torch.zeros(1, 2, s.num_body, 3)
    reactor = torch.full((1, 2, s.num_body, 3), 5.0)
    rw = s.body_names.index("RightHand")
    reactor[0, 1, rw] = torch.tensor([0.1, 0.0, 0.0])   # frame 1: right wrist at the actor
    a, r = interaction_masks(actor, reactor, s, threshold=0.35)
    assert r[0, 0].tolist() == [0, 0] and r[0, 1].tolist() == [0, 1]
    assert a[0, 1].tolist() == [1, 1]                    # actor wrists near that reactor wrist
    tokens = hand_token_masks(r, s)
    assert tokens.shape == (1, 2, s.num_hand)
    assert tokens[0, 1].tolist() == [0, 0, 0, 1, 1, 1]


def test_spatial_temporal_ablation_runs_and_differs_in_structure():
    cfg = load_config("cpu")
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cross_attention="spatial_temporal"))
    m = ReMoS.from_config(cfg, preset("cmu"), window=8).eval()
    s = m.skeleton
    x, a = torch.randn(2, 8, s.num_body, 3), torch.randn(2, 8, s.num_body, 3)
    out = m.body(x, torch.tensor([3, 400]), a)
    assert out.shape == x.shape and torch.isfinite(out).all()


@pytest.mark.parametrize("self_attention", ["full", "spatial_temporal"])
def test_factorized_self_attention_reaches_only_a_tokens_frame_and_joint(self_attention):
    """One decoder layer: with factorized self- and cross-attention, token (t, j) reads only
    tokens of frame t or joint j; full self-attention reads every token."""
    from model_core.config import ModelConfig
    from model_core.networks import DecoderLayer
    torch.manual_seed(0)
    cfg = ModelConfig(d_model=16, heads=2, ffn=32, dropout=0.0, decoder_layers=1, encoder_layers=0,
                      self_attention=self_attention, cross_attention="spatial_temporal")
    layer = DecoderLayer(cfg).eval()
    frames, joints = 5, 4
    x = torch.randn(1, frames * joints, 16)
    memory, t_emb = torch.randn(1, frames * joints, 16), torch.randn(1, 16)
    def out(inp):
        with torch.no_grad():
            return layer(inp, memory, t_emb, frames).reshape(frames, joints, 16)
    base = out(x)
    moved = x.clone().reshape(frames, joints, 16)
    moved[3, 2] += torch.randn(16)                       # perturb frame 3, joint 2 (not by a constant: LayerNorm)
    delta = (out(moved.reshape(1, -1, 16)) - base).abs().amax(-1)
    assert delta[3, 0] > 1e-4 and delta[0, 2] > 1e-4     # same frame, same joint: reached
    other = delta[[0, 1, 2, 4]][:, [0, 1, 3]]            # neither its frame nor its joint
    if self_attention == "spatial_temporal":
        assert other.max() < 1e-6
    else:
        assert other.min() > 1e-4


def test_wrong_joint_count_is_named(model):
    with pytest.raises(ValueError, match="joints"):
        model.body.encode_actor(torch.randn(1, 8, 7, 3))


def test_skip_parametrization_passes_the_input_at_low_noise_and_the_network_at_high():
    """model.skip_sigma: x0 = c_skip x_t / sqrt(abar) + c_out F (EDM); plain x0 when 0."""
    config = load_config("cpu")
    plain_cfg = dataclasses.replace(config, model=dataclasses.replace(config.model, skip_sigma=0.0))
    skip_cfg = dataclasses.replace(config, model=dataclasses.replace(config.model, skip_sigma=0.5))
    torch.manual_seed(0)
    plain = ReMoS.from_config(plain_cfg, preset("cmu"), window=8).eval()
    skip = ReMoS.from_config(skip_cfg, preset("cmu"), window=8).eval()
    skip.load_state_dict(plain.state_dict())           # same weights: the skip is not stored
    j = plain.skeleton.num_body
    x, actor = torch.randn(2, 8, j, 3), torch.randn(2, 8, j, 3)
    ab = plain.schedule.alphas_cumprod
    with torch.no_grad():
        for t in (0, 100, plain.schedule.num_steps - 1):
            tt = torch.full((2,), t)
            f, d = plain.body(x, tt, actor), skip.body(x, tt, actor)
            sigma2 = (1 - ab[t]) / ab[t]
            c = float(0.25 / (sigma2 + 0.25))
            c_out = float(sigma2 ** 0.5 * 0.5 / (sigma2 + 0.25) ** 0.5)
            expected = c * x / float(ab[t]) ** 0.5 + c_out * f
            assert torch.allclose(d, expected, atol=1e-5), t
        # at t = 0 the noisy input passes through; at T - 1 the network's prediction does
        assert (skip.body(x, torch.zeros(2, dtype=torch.long), actor) - x).abs().max() < 0.01
    assert skip.body.skip_out[-1] > 0.49 and skip.body.skip_in[-1] < 0.03   # c_out -> s
    assert not any("skip" in k for k in skip.state_dict())


def test_skip_sigma_must_not_be_negative():
    from model_core.config import ConfigError, ModelConfig
    with pytest.raises(ConfigError, match="skip_sigma"):
        ModelConfig(skip_sigma=-1.0)
