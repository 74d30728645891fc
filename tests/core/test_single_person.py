"""Single-person data (ASF/AMC and CC BVH), the floor-relative window origin, the "no actor"
memory with classifier-free guidance, and the two-phase training recipe."""
import dataclasses

import numpy as np
import pytest
import torch

from model_core.checkpoint import load_checkpoint
from model_core.config import ConfigError, SamplerConfig
from model_core.model import ReMoS
from model_core.motion.asfamc import (AsfAmcError, bone_end_positions, joint_positions_from_amc, parse_amc,
                                      parse_asf, read_amc, read_asf)
from model_core.motion.bvh import read_bvh
from model_core.motion.dataset import solo_datasets
from model_core.motion.single import cc_to_cmu, load_solo_takes, trial_key
from model_core.normalization import to_model, to_world, window_frame
from model_core.research.prior_eval import knee_angles, seed_spread
from model_core.sampler import ReactionSampler
from model_core.skeleton import CMU_REST_OFFSETS_M, preset, rest_positions
from model_core.research.train import load_recipe, train


def starter_first_run():
    """The config of the shipped starter's first run (its single-person prior and pair phase)."""
    return load_recipe("cmu_starter_recipe")[0].config

TWO_BONES = """:version 1.10
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name upper
     direction 1 0 0
     length 2
     axis 0 0 0  XYZ
    dof rz
    limits (-180 180)
  end
  begin
     id 2
     name lower
     direction 1 0 0
     length 1
     axis 0 0 90  XYZ
    dof rx
    limits (-180 180)
  end
:hierarchy
  begin
    root upper
    upper lower
  end
"""


def test_asf_amc_forward_kinematics_units_and_axes():
    asf = parse_asf(TWO_BONES)
    assert asf.names == ("root", "upper", "lower") and asf.unit_m == pytest.approx(0.0254 / 0.45)
    amc = parse_amc(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 0 0 0 0 0\nupper 90\nlower 0\n"
                    "2\nroot 0 0 0 0 90 0\nupper 0\nlower 90\n", asf)
    ends = bone_end_positions(asf, amc) / asf.unit_m
    # frame 1: upper turned 90 deg about z points +y; root moved 1 along x
    np.testing.assert_allclose(ends[0], [[1, 0, 0], [1, 2, 0], [1, 3, 0]], atol=1e-9)
    # frame 2: root yawed 90 deg about y (x -> -z); lower's rx turns about its own x axis,
    # which its `axis 0 0 90` makes world y: the bone along x turns to -z, then the root's
    # yaw takes -z to -x
    np.testing.assert_allclose(ends[1][1], [0, 0, -2], atol=1e-9)
    np.testing.assert_allclose(ends[1][2], [-1, 0, -2], atol=1e-9)
    with pytest.raises(AsfAmcError, match="has 2 values"):
        parse_amc("1\nroot 0 0 0 0 0 0\nupper 1 2\nlower 0\n", asf)
    with pytest.raises(AsfAmcError, match="not in the ASF"):
        parse_amc("1\nroot 0 0 0 0 0 0\nelbow 1\n", asf)
    with pytest.raises(AsfAmcError, match="not an ASF"):
        parse_asf("hello")


def test_trial_keys_match_across_formats():
    assert trial_key("002_01") == trial_key("02_01") == "2_1"
    assert trial_key("walk") == "walk"


def test_asf_amc_and_cc_bvh_of_one_trial_agree_on_the_cmu_skeleton(cmu_single_dir):
    """Trial 02_01 in CMU's original AMC and in the CC BVH conversion, both on `cmu`."""
    sk = preset("cmu")
    asf = read_asf(cmu_single_dir / "asfamc" / "02" / "02.asf")
    amc = joint_positions_from_amc(sk, asf, read_amc(cmu_single_dir / "asfamc" / "02" / "02_01.amc", asf))
    cc = cc_to_cmu(read_bvh(cmu_single_dir / "bvh" / "002_01.bvh"), sk)[1:]
    n = min(len(amc[::2]), len(cc))
    amc, cc = amc[::2][:n], cc[:n]      # 120 fps -> the BVH's 60 fps
    knee_diff = np.abs(knee_angles(amc, sk) - knee_angles(cc, sk)).mean()
    assert knee_diff < 4.0, knee_diff
    travel = lambda p: np.linalg.norm(p[-1, 0, [0, 2]] - p[0, 0, [0, 2]])
    assert travel(amc) == pytest.approx(travel(cc), rel=0.05) and travel(amc) > 2.0
    rel = lambda p: p - p[:, :1]
    assert np.linalg.norm(rel(amc) - rel(cc), axis=-1).mean() < 0.08     # metres, per joint
    # the CC retarget keeps the cmu bone lengths exactly
    rest = rest_positions(sk, CMU_REST_OFFSETS_M)
    for j, p in enumerate(sk.parents):
        if p >= 0:
            want = np.linalg.norm(rest[j] - rest[p])
            np.testing.assert_allclose(np.linalg.norm(cc[:, j] - cc[:, p], axis=-1), want, atol=1e-9)


def test_solo_trials_load_grounded_and_held_out_whole(cmu_single_dir):
    sk = preset("cmu")
    cfg = starter_first_run().data
    cfg = dataclasses.replace(cfg, solo_root=str(cmu_single_dir))
    train_set, val_set = solo_datasets(cfg, sk)
    train_trials = {trial_key(s.take) for s in train_set.segments}
    val_trials = {trial_key(s.take) for s in val_set.segments}
    assert val_trials == {trial_key(h) for h in cfg.solo_holdout} and not train_trials & val_trials
    assert len(train_trials) + len(val_trials) == 61
    item = train_set[0]
    assert float(item["actor_present"]) == 0.0 and not item["actor_body"].any()
    feet = np.concatenate([s.a[:, sk.indices(sk.feet), 1].min(1) for s in train_set.segments])
    assert 0.0 < np.percentile(feet, 5) < 0.05          # planted feet on the floor, not under it
    with pytest.raises(ConfigError, match="solo_holdout"):
        solo_datasets(dataclasses.replace(cfg, solo_holdout=("999_99",)), sk)


def test_first_frame_ground_origin_keeps_heights_and_the_actors_path():
    sk = preset("cmu")
    rest = rest_positions(sk, CMU_REST_OFFSETS_M) + [0.0, 0.95, 0.0]
    walk = rest[None] + np.linspace(0, 1, 12)[:, None, None] * np.array([0.5, 0.0, 1.0])
    frame = window_frame(walk, sk, "first_frame_ground")
    body, hands = to_model(walk, frame, sk)
    assert body[:, 0, 1] == pytest.approx(0.95)                       # the root height, floor-relative
    assert np.linalg.norm(body[-1, 0] - body[0, 0]) == pytest.approx(np.sqrt(1.25))   # the path stays
    np.testing.assert_allclose(to_world(body, hands, frame, sk), walk, atol=1e-6)
    per_frame = to_model(walk, window_frame(walk, sk), sk)[0]
    assert np.abs(per_frame[:, 0]).max() < 1e-6                       # the paper's: root at 0 always
    with pytest.raises(ValueError, match="origin"):
        window_frame(walk, sk, "sideways")


def _null_model(**model):
    # the sampler fused over 8-frame windows (the starter's continued windows need longer ones)
    cfg = dataclasses.replace(starter_first_run(), sampler=SamplerConfig())
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, d_model=16, heads=2, ffn=32, **model))
    torch.manual_seed(0)
    return ReMoS.from_config(cfg, preset("cmu"), window=8)


def test_no_actor_memory_and_classifier_free_guidance():
    model = _null_model().eval()
    sk = model.skeleton
    x_t = torch.randn(2, 8, sk.num_body, 3)
    t = torch.tensor([10, 10])
    actor = torch.randn(2, 8, sk.num_body, 3)
    memory = model.actor_memory("body", actor)
    plain = model.body.denoise(x_t, t, memory)
    assert torch.equal(model.guided_denoise("body", x_t, t, memory, strength=1.0), plain)
    uncond = model.body.denoise(x_t, t, model.null_memory("body", 2, 8))
    assert torch.allclose(model.guided_denoise("body", x_t, t, memory, strength=0.0), uncond, atol=1e-6)
    strong = model.guided_denoise("body", x_t, t, memory, strength=2.0)
    assert torch.allclose(strong, 2 * plain - uncond, atol=1e-5)
    # an absent actor is ignored: the loss does not depend on what its arrays hold
    batch = {"actor_body": actor, "reactor_body": torch.randn(2, 8, sk.num_body, 3),
             "actor_hands": torch.zeros(2, 8, sk.num_hand, 3), "reactor_hands": torch.zeros(2, 8, sk.num_hand, 3),
             "actor_present": torch.zeros(2)}
    gen = lambda: torch.Generator().manual_seed(3)
    a, _ = model.stage_loss("body", batch, generator=gen())
    b, _ = model.stage_loss("body", {**batch, "actor_body": actor + 1.0}, generator=gen())
    c, _ = model.stage_loss("body", {**batch, "actor_present": torch.ones(2)}, generator=gen())
    assert torch.equal(a, b) and not torch.equal(a, c)
    # the sampler's reaction strength acts on models with the memory, and only there
    world = rest_positions(sk, CMU_REST_OFFSETS_M)[None].repeat(8, 0) + [0.0, 0.95, 0.0]
    cfgs = [dataclasses.replace(model.config.sampler, steps=3, reaction_strength=w, window_overlap=2)
            for w in (1.0, 3.0)]
    one, three = (ReactionSampler(model, c, "cpu").run(world, seed=1).run_to_end() for c in cfgs)
    assert np.abs(one - three).max() > 1e-4
    # the hand stage's own strength moves the hands only, and a user's strength is both stages'
    hands3 = dataclasses.replace(cfgs[0], hand_reaction_strength=3.0)
    out = ReactionSampler(model, hands3, "cpu").run(world, seed=1).run_to_end()
    np.testing.assert_array_equal(out[:, :, sk.body_indices], one[:, :, sk.body_indices])
    assert np.abs(out[:, :, sk.hand_indices] - one[:, :, sk.hand_indices]).max() > 1e-4
    assert hands3.at_strength(0.5).stage_reaction_strength("hand") == 0.5
    for bad in (11.0, "1", True):
        with pytest.raises(ConfigError, match="hand_reaction_strength"):
            dataclasses.replace(cfgs[0], hand_reaction_strength=bad)
    plain_model = _null_model(null_actor=False)
    one, three = (ReactionSampler(plain_model, c, "cpu").run(world, seed=1).run_to_end() for c in cfgs)
    np.testing.assert_array_equal(one, three)


def test_seed_spread_ignores_the_root():
    base = np.random.default_rng(0).normal(size=(1, 5, 31, 3)).repeat(3, 0)
    moved = base + np.arange(3)[:, None, None, None]            # the same pose, other places
    assert seed_spread(moved, preset("cmu")) == pytest.approx(0.0, abs=1e-9)
    assert seed_spread(moved + np.arange(3)[:, None, None, None] * 0.01 * np.eye(3)[0] *
                       (np.arange(31) > 0)[None, None, :, None], preset("cmu")) > 0


def _tiny_run(cfg, cmu_single_dir, cmu_pair_dir, tmp_path, **train_options):
    """cfg shrunk to a seconds-long run on the shared data: a 16-wide model, 8-frame windows,
    2 pretraining steps, then train_options (steps, stages) on the pairs."""
    return dataclasses.replace(
        cfg, model=dataclasses.replace(cfg.model, d_model=16, heads=2, ffn=32, decoder_layers=1),
        data=dataclasses.replace(cfg.data, solo_root=str(cmu_single_dir), root=str(cmu_pair_dir.parent),
                                 window=8),
        train=dataclasses.replace(cfg.train, pretrain_steps=2, batch_size=4, log_every=1,
                                  validate_every=10 ** 6, checkpoint_every=10 ** 6, out_dir=str(tmp_path),
                                  **train_options))


@pytest.mark.slow
def test_both_phases_of_both_stages_train_from_the_shared_single_person_data(cmu_single_dir, cmu_pair_dir, tmp_path):
    """pretrain on single-person windows, then pair + single windows with actor dropout."""
    torch.set_num_threads(1)
    cfg = _tiny_run(starter_first_run(), cmu_single_dir, cmu_pair_dir, tmp_path, steps=2)
    model = load_checkpoint(train(cfg))
    info = model.checkpoint_extra["train"]
    assert set(info["stages"]) == {"body", "hand"} and info["stages"]["body"]["steps"] == 4
    assert info["solo_train_windows"] > 1000 and info["solo_val_windows"] > 0
    assert set(model.null_actor) == {"body", "hand"}
    fresh = _null_model(decoder_layers=1)
    assert not torch.equal(model.null_actor["body"], fresh.null_actor["body"])   # it trained
    with pytest.raises(ValueError, match="null_actor"):
        train(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, null_actor=False)))


@pytest.mark.slow
def test_pair_steps_that_train_the_actor_pathway_keep_the_single_person_prior(cmu_single_dir, cmu_pair_dir, tmp_path):
    """pair_trains = "actor": after pretraining only the actor encoder, cross-attention and
    "no actor" memory change; the prior is saved on its own at the phase switch."""
    torch.set_num_threads(1)
    cfg = _tiny_run(starter_first_run(), cmu_single_dir, cmu_pair_dir, tmp_path, steps=3, stages=("body",),
                    pair_trains="actor")
    assert cfg.train.pair_trains == "actor"
    final = load_checkpoint(train(cfg))
    prior = load_checkpoint(tmp_path / "pretrained_body.pt")
    actor = {id(p) for p in final.stage_parameters("body", "actor")}
    before = dict(prior.body.named_parameters())
    kept, trained = [], []
    for name, p in final.body.named_parameters():
        (trained if id(p) in actor else kept).append((name, torch.equal(p, before[name])))
    assert kept and all(same for _, same in kept), [n for n, same in kept if not same]
    assert trained and not all(same for _, same in trained)       # the actor pathway learned
    decoder = [n for n, _ in trained if n.startswith("layers.")]
    assert any("cross_attn" in n for n in decoder) and not any("self_attn" in n or "ffn" in n for n in decoder)
    assert not torch.equal(final.null_actor["body"], prior.null_actor["body"])
    assert all(p.requires_grad for p in final.parameters())       # nothing left frozen
    assert final.checkpoint_extra["train"]["stages"]["body"]["pair_trains"] == "actor"
    with pytest.raises(ConfigError, match="pair_trains"):
        dataclasses.replace(cfg.train, pair_trains="cross")


def test_step_rate_counts_alternating_feet_and_not_a_gliding_stance():
    from model_core.choreography import walking_actor
    from model_core.research.prior_eval import knee_angles, step_rate
    walk, skel = walking_actor(30.0)
    assert 1.0 < step_rate(walk, skel, 30.0) < 4.0               # a walker changes its lead foot
    # the same body frozen in mid-stride and slid along the walk's root path: knees bent, no steps
    frozen = walk[40][None] - walk[40, :1][None] + walk[:, :1]
    assert knee_angles(frozen, skel).min() < 170 and step_rate(frozen, skel, 30.0) == 0.0
