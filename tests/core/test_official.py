"""The official family against the test vectors made by running the authors' classes (SPEC.md §7)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model_core.official.diffusion import OfficialSchedule, arm_guidance, guidance_value, official_sample_loop
from model_core.official.networks import OfficialDenoiser, OfficialNetSpec, positional_table
from model_core.skeleton import preset

COMPAT = Path(__file__).resolve().parents[2].parent / "shared" / "official_compat"
KINDS = ("body", "hand")


def _need(name: str):
    path = COMPAT / name
    if not path.exists():
        pytest.skip(f"official test vectors not found at {path} (../shared is absent in a fresh clone)")
    return path


@pytest.fixture(scope="module")
def vectors() -> dict:
    return torch.load(_need("vectors_reduced.pt"), weights_only=True)


@pytest.fixture(scope="module")
def states() -> dict:
    return {k: torch.load(_need(f"{k}_state_dict_reduced.pt"), weights_only=True) for k in KINDS}


def _reference_freqs(net: OfficialDenoiser) -> torch.Tensor:
    """The time-embedding frequencies of the machine that made the vectors: the release takes a
    float32 exp, and that machine's kernel rounded frequency 11 of 32 one unit in the last place
    above the correctly rounded value (the vectors' f64 time embedding matches to 1e-17 with it,
    7e-9 without). Other CPUs round other frequencies (an AMD EPYC: frequency 3), so the strict
    f64 checks use this table and `test_time_frequencies_are_correctly_rounded` checks ours."""
    freqs = net.freqs.clone()
    freqs[11] = torch.nextafter(freqs[11], torch.tensor(float("inf")))
    return freqs


def _net(states, kind, dtype=torch.float32) -> OfficialDenoiser:
    net = OfficialDenoiser(OfficialNetSpec(kind, latent_dim=64, ff_size=128, num_layers=2, num_heads=4))
    net.load_state_dict(states[kind], strict=True)
    if dtype == torch.float64:
        net.freqs = _reference_freqs(net)
    return net.to(dtype).eval()


def test_time_frequencies_are_correctly_rounded():
    """exp(-ln(1e4) i / half) in float32, the same bits on every CPU."""
    import math
    net = OfficialDenoiser(OfficialNetSpec("body", latent_dim=64, ff_size=128, num_layers=2, num_heads=4))
    arg = -math.log(10000.0) * torch.arange(32, dtype=torch.float32) / 32   # the release's argument
    assert net.freqs.dtype == torch.float32
    assert torch.equal(net.freqs, torch.tensor([math.exp(a) for a in arg.tolist()], dtype=torch.float32))


def _inputs(vectors, kind, dtype=torch.float32):
    i = vectors["inputs"]
    actor = i["body_actor"] if kind == "body" else i["hand_cond"]
    return i[f"{kind}_x_t"].to(dtype), i[f"{kind}_timesteps"], actor.to(dtype)


def _max_diff(a, b) -> float:
    return float((a.double() - b.double()).abs().max())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-10)])
def test_forward_outputs_and_attention_logits(vectors, states, kind, dtype, tol):
    net = _net(states, kind, dtype)
    x_t, t, actor = _inputs(vectors, kind, dtype)
    suffix = "f32" if dtype == torch.float32 else "f64"
    out = vectors["outputs"]
    with torch.no_grad():
        x0, s_logits, c_logits = net(x_t, t, actor)
        n = 54 if kind == "body" else 44
        assert x0.dtype == dtype and x0.shape == x_t.shape
        assert _max_diff(x0, out[f"{kind}_out_{suffix}"]) <= tol
        assert _max_diff(net.time_embedding(t), out[f"{kind}_time_emb_{suffix}"]) <= tol
        assert _max_diff(s_logits[:, :n, :n], out[f"{kind}_s_attn_slice_{suffix}"]) <= tol
        assert _max_diff(c_logits[:, :n, :n], out[f"{kind}_c_attn_slice_{suffix}"]) <= tol
    assert out[f"{kind}_out_{suffix}"].abs().max() > 0.05  # the vectors are not trivially zero


@pytest.mark.parametrize("kind", KINDS)
def test_intermediates_float32(vectors, states, kind):
    net = _net(states, kind)
    x_t, t, actor = _inputs(vectors, kind)
    flags = actor[..., 66:] if kind == "hand" else None
    out = vectors["outputs"]
    with torch.no_grad():
        tokens = net.encode_actor(actor)
        assert _max_diff(tokens, out[f"{kind}_actor_enc_f32"]) <= 1e-5
        block0, _, _ = net.decode(x_t, t, tokens, flags, stop_after=0)
        assert _max_diff(block0, out[f"{kind}_dec0_out_f32"]) <= 1e-5


def test_quirks_matter(vectors, states):
    """The hand's query-row mask changes the output (a port that dropped it would fail the
    vector tests above), and the stored positional tables are the release's formula."""
    hand = _net(states, "hand")
    x_t, t, actor = _inputs(vectors, "hand")
    with torch.no_grad():
        ref = hand(x_t, t, actor)[0]
        all_on = actor.clone()
        all_on[..., 66:] = 1.0
        assert _max_diff(hand(x_t, t, all_on)[0], ref) > 1e-4
    for kind in KINDS:  # the stored positional tables are the release's formula
        pe = states[kind]["m1_temporal_pos_encoder.pe"]
        assert _max_diff(positional_table(pe.shape[1], pe.shape[2]), pe) <= 1e-7


def test_schedule_matches_release(vectors):
    schedule, d = OfficialSchedule(500), vectors["diffusion"]
    for name in ("betas", "alphas_cumprod", "posterior_mean_coef1", "posterior_mean_coef2",
                 "posterior_log_variance_clipped"):
        assert _max_diff(getattr(schedule, name), d[name]) <= 1e-12, name


def test_one_reverse_step_and_guidance(vectors, states):
    net, d, i = _net(states, "body"), vectors["diffusion"], vectors["inputs"]
    x_t, t, actor = _inputs(vectors, "body")
    schedule = OfficialSchedule(500)
    with torch.no_grad():
        x0 = net(x_t, t, actor)[0]
    mean, log_var = schedule.p_mean_variance(x0, x_t, t)
    assert _max_diff(mean, d["body_step_mean_f32"]) <= 1e-5
    assert _max_diff(log_var, d["body_step_log_variance_f32"]) <= 1e-5
    sample = schedule.p_sample(x0, x_t, t, d["body_step_noise"])
    assert _max_diff(sample, d["body_step_sample_f32"]) <= 1e-5
    assert abs(float(guidance_value(sample, actor, i["contacts"]) - d["body_guidance_value_f32"])) <= 1e-6
    x = sample.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(guidance_value(x, actor, i["contacts"]), x)
    assert _max_diff(grad, d["body_guidance_grad_f32"]) <= 1e-8   # values are ~9e-4
    assert grad.abs().max() > 1e-4
    guided = arm_guidance(sample, actor, i["contacts"])
    assert _max_diff(guided, d["body_step_sample_after_guidance_f32"]) <= 1e-5


@pytest.mark.slow
def test_seeded_500_step_chains(vectors, states):
    """The release's full loop (seed 0 in place of the clock): body with guidance, hands without."""
    d, i = vectors["diffusion"], vectors["inputs"]
    schedule = OfficialSchedule(500)
    for kind in KINDS:
        net = _net(states, kind)
        x_t, _, actor = _inputs(vectors, kind)
        flags = actor[..., 66:] if kind == "hand" else None
        with torch.no_grad():
            tokens = net.encode_actor(actor)
            guide = (lambda s: arm_guidance(s, actor, i["contacts"])) if kind == "body" else None
            seen = set()
            for step in official_sample_loop(lambda x, t: net.decode(x, t, tokens, flags)[0], tuple(x_t.shape),
                                             schedule, torch.Generator().manual_seed(0), guide):
                if step.t in (499, 250, 0):
                    seen.add(step.t)
                    assert _max_diff(step.sample, d[f"{kind}_chain_sample_t{step.t}_f32"]) <= 1e-4
                    assert _max_diff(step.pred_xstart, d[f"{kind}_chain_pred_xstart_t{step.t}_f32"]) <= 1e-4
        assert seen == {499, 250, 0}


def _key_file(name: str) -> dict[str, tuple[int, ...]]:
    rows = [line.split("\t") for line in _need(name).read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    return {k: tuple(int(v) for v in shape.strip("()").split(",") if v.strip()) for k, shape, *_ in rows}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("reduced", [False, True])
def test_state_dict_keys_and_shapes(kind, reduced):
    want = _key_file(f"keys_{kind}{'_reduced' if reduced else ''}.txt")
    spec = (OfficialNetSpec(kind, 64, 128, 2, 4) if reduced else OfficialNetSpec(kind))
    got = {k: tuple(v.shape) for k, v in OfficialDenoiser(spec).state_dict().items()}
    assert got == want
    if not reduced:
        assert len(got) == 278
        assert sum(p.numel() for p in OfficialDenoiser(spec).parameters()) == 8_706_307


def test_remocap_skeleton_is_the_release_order():
    skel = preset("remocap")
    body = ("Hips RightUpLeg RightLeg RightFoot RightToeBase RightToeBaseEnd LeftUpLeg LeftLeg LeftFoot "
            "LeftToeBase LeftToeBaseEnd Spine Spine1 Spine2 Spine3 RightShoulder RightArm RightForeArm "
            "RightHand LeftShoulder LeftArm LeftForeArm LeftHand Spine4 Neck Head HeadEnd").split()
    assert list(skel.body_names) == body
    parents = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 15, 16, 17, 14, 19, 20, 21, 14, 23, 24, 25]
    assert [skel.parents[skel.index(n)] for n in body] == parents
    fingers = ["Pinky1", "Pinky3End", "Ring1", "Ring3End", "Middle1", "Middle3End", "Index1", "Index3End",
               "Thumb1", "Thumb3End"]
    for side, names in (("Right", skel.hand_right), ("Left", skel.hand_left)):
        assert list(names) == [f"{side}HandWrist"] + [f"{side}Hand{f}" for f in fingers]


def test_cmu_actor_maps_onto_remocap(cmu_pair_dir):
    from model_core.motion.bvh import joint_positions_for, read_bvh
    from model_core.rig.skeleton_map import map_positions

    cmu, remocap = preset("cmu"), preset("remocap")
    pos = joint_positions_for(cmu, read_bvh(cmu_pair_dir / "a.bvh"), 0.0564)[1:]
    out = map_positions(pos, cmu, remocap)
    assert out.shape == (pos.shape[0], remocap.num_joints, 3) and np.isfinite(out).all()
    for name in ("Hips", "LeftHand", "RightFoot", "Head"):
        np.testing.assert_allclose(out[:, remocap.index(name)], pos[:, cmu.index(name)])
    for side in ("Left", "Right"):
        wrist = out[:, remocap.index(f"{side}Hand")]
        np.testing.assert_allclose(out[:, remocap.index(f"{side}HandWrist")], wrist)
        tips = [out[:, remocap.index(f"{side}Hand{f}3End")] for f in ("Pinky", "Ring", "Middle", "Index", "Thumb")]
        reach = np.linalg.norm(np.stack(tips) - wrist, axis=-1)
        assert (reach > 0.06).all() and (reach < 0.2).all()  # a hand-sized hand on every frame
        # the fingers move with the forearm: middle tip ahead of the wrist along the forearm
        fore = wrist - out[:, remocap.index(f"{side}ForeArm")]
        assert (np.sum((tips[2] - wrist) * fore, axis=-1) > 0).all()
        # the thumb is on the thumb's side of the hand axis in every frame
        axis = pos[:, cmu.index(f"{side}HandIndex1End")] - wrist
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        thumb_side = pos[:, cmu.index(f"{side[0]}ThumbEnd")] - wrist
        thumb_side -= np.sum(thumb_side * axis, axis=-1, keepdims=True) * axis
        assert (np.sum((tips[4] - tips[0]) * thumb_side, axis=-1) > 0).all()
    # spine joints climb from the hips to the neck
    heights = [out[:, remocap.index(n), 1].mean() for n in ("Hips", "Spine", "Spine1", "Spine2", "Spine3",
                                                            "Spine4", "Neck", "Head", "HeadEnd")]
    assert all(b > a for a, b in zip(heights, heights[1:]))
    back = map_positions(out, remocap, cmu)
    for name in ("Hips", "LeftArm", "RightForeArm", "LeftToeBase"):
        np.testing.assert_allclose(back[:, cmu.index(name)], pos[:, cmu.index(name)])
