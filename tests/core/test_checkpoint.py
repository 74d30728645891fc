import os

import numpy as np
import pytest
import torch

from model_core.checkpoint import CheckpointError, describe_checkpoint, load_checkpoint, save_checkpoint
from model_core.config import load_config
from model_core.model import ReMoS
from model_core.normalization import Stats
from model_core.sampler import ReactionSampler
from model_core.skeleton import preset


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    m = ReMoS.from_config(load_config("cpu"), preset("cmu"), fps=30.0, window=16)
    rng = np.random.default_rng(0)
    m.set_stats(Stats(rng.normal(size=(25, 3)).astype(np.float32), np.full((25, 3), 0.3, np.float32)), None)
    return m, save_checkpoint(tmp_path / "m.pt", m, {"note": "test"})


def test_round_trip_keeps_weights_stats_and_metadata(saved):
    m, path = saved
    back = load_checkpoint(path)
    assert back.skeleton == m.skeleton and back.fps == 30.0 and back.window == 16
    assert back.config == m.config and back.checkpoint_extra == {"note": "test"}
    for k, v in m.state_dict().items():
        torch.testing.assert_close(back.state_dict()[k], v)
    actor = np.random.default_rng(1).normal(size=(16, 31, 3)) * 0.2
    cfg = m.config.sampler.__class__(steps=4)
    a = ReactionSampler(m, cfg, "cpu").run(actor, seed=2).run_to_end()
    b = ReactionSampler(back, cfg, "cpu").run(actor, seed=2).run_to_end()
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert describe_checkpoint(path)["skeleton"] == "cmu"


class _Payload:
    def __reduce__(self):
        return (os.system, ("echo this should never run",))


def test_pickled_code_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "remos-checkpoint", "version": 1, "x": _Payload()}, path)
    with pytest.raises(CheckpointError, match="refused for safety"):
        load_checkpoint(path)


def test_missing_corrupt_foreign_and_future_files(tmp_path, saved):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(saved[1].read_bytes()[:200])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a ReMoS checkpoint"):
        load_checkpoint(foreign)
    payload = torch.load(saved[1], weights_only=True)
    payload["version"] = 99
    future = tmp_path / "future.pt"
    torch.save(payload, future)
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(future)


def test_checkpoint_from_another_skeleton_is_refused(saved, tmp_path):
    with pytest.raises(CheckpointError, match="skeleton 'cmu'"):
        load_checkpoint(saved[1], expect_skeleton="remocap")
    payload = torch.load(saved[1], weights_only=True)
    payload["skeleton"] = preset("remocap").describe()
    swapped = tmp_path / "swapped.pt"
    torch.save(payload, swapped)
    # weights made for one skeleton, stored with another: refused before any network is built
    with pytest.raises(CheckpointError, match="do not fit the stored skeleton/config"):
        load_checkpoint(swapped)


def test_set_defaults_stores_sampler_settings_and_keeps_the_weights(saved, tmp_path, capsys):
    """`python -m model_core set-defaults`: the sampler settings change, the weights and the
    metadata stay, the change is recorded; bad keys and values are refused with the allowed ones."""
    from model_core.__main__ import main
    from model_core.config import ConfigError
    from model_core.cli.set_defaults import parse_setting, set_sampler_defaults

    _model, path = saved
    out = tmp_path / "calibrated.pt"
    assert main(["set-defaults", str(path), "--sampler", "reaction_strength=0.5",
                 "--sampler", "method=dpmpp2m", "--out", str(out)]) == 0
    assert "reaction_strength = 0.5" in capsys.readouterr().out
    before, after = load_checkpoint(path), load_checkpoint(out)
    assert after.config.sampler.reaction_strength == 0.5 and after.config.sampler.method == "dpmpp2m"
    assert before.config.sampler.reaction_strength == 1.0               # --out: the original is untouched
    for a, b in zip(before.state_dict().values(), after.state_dict().values()):
        assert torch.equal(a, b)
    history = after.checkpoint_extra["sampler_defaults"]
    assert history == [{"reaction_strength": [1.0, 0.5], "method": ["ddim", "dpmpp2m"]}]
    assert {k: v for k, v in after.checkpoint_extra.items() if k != "sampler_defaults"} == before.checkpoint_extra
    set_sampler_defaults(out, {"steps": 8})                               # in place, history grows
    assert len(load_checkpoint(out).checkpoint_extra["sampler_defaults"]) == 2
    assert parse_setting("bound_root_speed=false") == ("bound_root_speed", False)
    with pytest.raises(ConfigError, match="unknown key"):
        set_sampler_defaults(out, {"reaction_strenght": 0.5})
    with pytest.raises(ConfigError, match="reaction_strength"):
        set_sampler_defaults(out, {"reaction_strength": 20.0})
    assert main(["set-defaults", str(out), "--sampler", "steps"]) == 2      # not KEY=VALUE: one line, exit 2
    assert "KEY=VALUE" in capsys.readouterr().err
