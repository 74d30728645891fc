from pathlib import Path

import numpy as np
import pytest

from model_core.config import ConfigError, load_config, config_from_dict
from model_core.normalization import to_model, to_world, window_frame, yup_from_zup, zup_from_yup
from model_core.skeleton import preset


def test_presets_have_the_papers_joint_counts():
    cmu, remocap = preset("cmu"), preset("remocap")
    assert cmu.num_joints == 31 and cmu.num_hand == 6 and cmu.num_body == 25
    assert remocap.num_body == 27 and len(remocap.hand_left) == 11 and remocap.num_hand == 22


def test_mirror_permutation_swaps_sides():
    s = preset("cmu")
    perm = s.mirror_permutation
    assert s.joint_names[perm[s.index("LeftHand")]] == "RightHand"
    assert s.joint_names[perm[s.index("LThumbEnd")]] == "RThumbEnd"
    assert s.joint_names[perm[s.index("Hips")]] == "Hips"
    assert sorted(perm.tolist()) == list(range(s.num_joints))


def test_unknown_config_key_is_refused_with_its_name():
    with pytest.raises(ConfigError, match="dmodel"):
        config_from_dict({"model": {"dmodel": 3}})
    with pytest.raises(ConfigError, match="sampler.method"):
        config_from_dict({"sampler": {"method": "euler"}})
    with pytest.raises(ConfigError, match="model.self_attention"):
        config_from_dict({"model": {"self_attention": "axial"}})
    with pytest.raises(ConfigError, match="no config named"):
        load_config("nonexistent")


@pytest.mark.parametrize("key, value", [("contact_guidance", 1.5), ("reaction_strength", 11.0),
                                        ("hand_reaction_strength", -1.0), ("relocation_speed", -1.0),
                                        ("actor_pace_factor", -0.5), ("actor_pace_factor", float("nan")),
                                        ("constraint_falloff", -1), ("window_batch", 0)])
def test_every_sampler_range_is_checked(key, value):
    with pytest.raises(ConfigError, match=f"sampler.{key}"):
        config_from_dict({"sampler": {key: value}})


def test_paper_config_values():
    cfg = load_config("paper")
    assert (cfg.model.d_model, cfg.model.decoder_layers, cfg.model.heads) == (256, 6, 4)
    assert cfg.diffusion.steps == 500 and cfg.diffusion.beta_start == 2e-4


def test_normalization_round_trip_and_canonical_facing():
    s = preset("cmu")
    rng = np.random.default_rng(0)
    actor = rng.normal(size=(10, s.num_joints, 3))
    reactor = rng.normal(size=(10, s.num_joints, 3))
    frame = window_frame(actor, s)
    body, hands = to_model(reactor, frame, s)
    back = to_world(body, hands, frame, s)
    np.testing.assert_allclose(back, reactor, atol=1e-5)
    abody, _ = to_model(actor, frame, s)
    np.testing.assert_allclose(abody[:, s.body_names.index("Hips")], 0.0, atol=1e-6)


def test_zup_yup_round_trip():
    p = np.array([[1.0, -2.0, 3.0]])
    np.testing.assert_allclose(zup_from_yup(yup_from_zup(p)), p)
    np.testing.assert_allclose(yup_from_zup(np.array([0.0, 0.0, 1.0])), [0.0, 1.0, 0.0])


def test_nan_input_is_named():
    s = preset("cmu")
    actor = np.zeros((4, s.num_joints, 3))
    actor[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="frame 2"):
        window_frame(actor, s)


def test_base_inheritance_overrides_only_what_it_names(tmp_path):
    child = tmp_path / "child.toml"
    child.write_text('base = "cmu_starter"\n[model]\ncross_attention = "spatial_temporal"\n')
    cfg, parent = load_config(child), load_config("cmu_starter")
    assert cfg.model.cross_attention == "spatial_temporal" and cfg.model.self_attention == "full"
    assert cfg.model.d_model == parent.model.d_model and cfg.data == parent.data
    loop = tmp_path / "loop.toml"
    loop.write_text(f'base = "{loop}"\n')
    with pytest.raises(ConfigError, match="loops"):
        load_config(loop)


def test_every_shipped_config_and_research_config_loads():
    from model_core.config import named_configs
    from model_core.research.train import is_recipe, load_recipe
    research = Path(__file__).resolve().parents[2] / "experiments" / "configs"
    for name in named_configs() + sorted(research.glob("*.toml")):
        load_recipe(name) if is_recipe(name) else load_config(name)
