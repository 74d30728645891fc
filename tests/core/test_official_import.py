"""import-official: release files in, one of our checkpoints out, bad files refused; the
converted checkpoint driven by our sampler and the generate CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from model_core.__main__ import main as cli
from model_core.checkpoint import describe_checkpoint, load_checkpoint
from model_core.official.importer import OfficialImportError, import_official
from model_core.official.model import OfficialReMoS, contact_flags
from model_core.sampler import ReactionSampler
from model_core.skeleton import preset

COMPAT = Path(__file__).resolve().parents[2].parent / "shared" / "official_compat"


class NotAWeight:
    """Anything a weights-only load must refuse."""


@pytest.fixture(scope="module")
def release(tmp_path_factory) -> dict[str, Path]:
    """The reduced state dicts stored the way the release stores its networks."""
    if not (COMPAT / "body_state_dict_reduced.pt").exists():
        pytest.skip(f"official test vectors not found at {COMPAT} (../shared is absent in a fresh clone)")
    folder = tmp_path_factory.mktemp("release")
    out = {}
    for kind in ("body", "hand"):
        state = torch.load(COMPAT / f"{kind}_state_dict_reduced.pt", weights_only=True)
        out[kind] = folder / f"exp_{kind}_000600.p"
        torch.save({"model_pose": state}, out[kind])
        out[kind + "_state"] = state
    return out


@pytest.fixture(scope="module")
def converted(release, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("converted") / "remos_lindyhop.pt"
    assert cli(["import-official", "--body", str(release["body"]), "--hands", str(release["hand"]),
                "--out", str(path)]) == 0
    return path


def test_converted_checkpoint_holds_the_release_networks_exactly(release, converted):
    info = describe_checkpoint(converted)
    assert info["family"] == "official" and info["skeleton"] == "remocap"
    assert info["fps"] == 20.0 and info["window"] == 20
    assert "non-commercial" in info["extra"]["licence"] and "no rotation" in info["extra"]["normalization"]
    model = load_checkpoint(converted)
    assert isinstance(model, OfficialReMoS) and model.skeleton.joint_names == preset("remocap").joint_names
    for kind in ("body", "hand"):
        net = getattr(model, kind)
        state = net.state_dict()
        assert set(state) == set(release[kind + "_state"])
        for key, value in release[kind + "_state"].items():
            assert torch.equal(state[key], value), key
        assert (net.spec.latent_dim, net.spec.ff_size, net.spec.num_layers, net.spec.num_heads) == (64, 128, 2, 4)
    # through the checkpoint the network still gives the stored output
    vectors = torch.load(COMPAT / "vectors_reduced.pt", weights_only=True)
    i = vectors["inputs"]
    with torch.no_grad():
        x0 = model.body(i["body_x_t"], i["body_timesteps"], i["body_actor"])[0]
    assert float((x0 - vectors["outputs"]["body_out_f32"]).abs().max()) <= 1e-5


def test_heads_come_from_args_or_default_to_four(release, tmp_path, capsys):
    logs = []
    import_official(release["body"], release["hand"], tmp_path / "a.pt", log=logs.append)
    assert any("4 attention heads assumed" in line for line in logs)
    args = tmp_path / "exp_4_args.args"
    args.write_text(json.dumps({"num_head": 2, "num_head_hands": 8, "frames": 20}))
    import_official(release["body"], release["hand"], tmp_path / "b.pt", args, log=logs.append)
    model = load_checkpoint(tmp_path / "b.pt")
    assert (model.body.spec.num_heads, model.hand.spec.num_heads) == (2, 8)
    args.write_text(json.dumps({"num_head": 3}))  # 64 channels do not split into 3 heads
    with pytest.raises(OfficialImportError, match="not divisible by 3 heads"):
        import_official(release["body"], release["hand"], tmp_path / "c.pt", args, log=logs.append)


def test_pickled_code_is_refused(release, tmp_path, capsys):
    bad = tmp_path / "evil.p"
    torch.save({"model_pose": release["body_state"], "payload": NotAWeight()}, bad)
    with pytest.raises(OfficialImportError, match="pickled Python objects"):
        import_official(bad, release["hand"], tmp_path / "x.pt", log=lambda m: None)
    assert cli(["import-official", "--body", str(bad), "--hands", str(release["hand"]),
                "--out", str(tmp_path / "x.pt")]) == 2
    assert "refused for safety" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def _save(tmp_path, name, state) -> Path:
    path = tmp_path / name
    torch.save({"model_pose": state}, path)
    return path


@pytest.mark.parametrize("change,message", [
    (lambda s: s.pop("out.bias"), r"1 missing: \['out.bias'\]"),
    (lambda s: s.update(extra=torch.zeros(3)), r"1 unexpected: \['extra'\]"),
    (lambda s: s.update({"m1_temporal_pos_encoder.pe": torch.zeros(1, 541, 64)}), "not a whole number of frames"),
    (lambda s: s.update({"motion1_pre_proj.weight": torch.zeros(64, 6)}), "takes 6 features"),
    (lambda s: s.update({"out.weight": torch.zeros(4, 64)}), r"wrong shape: \['out.weight \(4, 64\)"),
])
def test_shapes_no_release_has_are_refused(release, tmp_path, change, message):
    state = dict(release["body_state"])
    change(state)
    with pytest.raises(OfficialImportError, match=message):
        import_official(_save(tmp_path, "body.p", state), release["hand"], tmp_path / "x.pt", log=lambda m: None)


def test_body_and_hand_from_different_windows_are_refused(release, tmp_path):
    state = dict(release["hand_state"])
    for key in ("m1_temporal_pos_encoder.pe", "m2_temporal_pos_encoder.pe"):
        state[key] = torch.zeros(1, 22 * 10, 64)
    with pytest.raises(OfficialImportError, match="not one release"):
        import_official(release["body"], _save(tmp_path, "hand.p", state), tmp_path / "x.pt", log=lambda m: None)
    with pytest.raises(OfficialImportError, match="is not a released ReMoS network"):
        import_official(_save(tmp_path, "list.p", None), release["hand"], tmp_path / "y.pt", log=lambda m: None)


def test_contact_flags_follow_the_release_columns():
    skel = preset("remocap")
    actor, reactor = torch.zeros(1, 1, 27, 3), torch.zeros(1, 1, 27, 3)
    left, right = (int(i) for i in skel.wrists_in_body)
    actor[..., left, :] = torch.tensor([0.3, 1.0, 0.0])
    actor[..., right, :] = torch.tensor([-0.3, 1.0, 0.0])
    reactor[..., left, :] = torch.tensor([-0.3, 1.0, 0.1])   # near the actor's right wrist
    reactor[..., right, :] = torch.tensor([3.0, 1.0, 0.0])
    # columns: (actor R, reactor R), (L, L), (actor L, reactor R), (actor R, reactor L)
    assert contact_flags(actor, reactor, skel, 0.25)[0, 0].tolist() == [0.0, 0.0, 0.0, 1.0]


def test_sampler_drives_the_official_model(converted, cmu_pair_dir):
    from model_core.motion.bvh import joint_positions_for, read_bvh
    from model_core.rig.skeleton_map import map_positions

    model = load_checkpoint(converted)
    cmu, remocap = preset("cmu"), preset("remocap")
    actor = map_positions(joint_positions_for(cmu, read_bvh(cmu_pair_dir / "a.bvh"), 0.0564)[1:121:6], cmu, remocap)
    config = model.config.sampler
    assert config.method == "ddpm" and config.guidance_kind == "official"
    from dataclasses import replace
    fast = replace(config, method="ddim", steps=4)
    sampler = ReactionSampler(model, fast, device="cpu")
    a = sampler.run(actor, variations=2, seed=3).run_to_end()
    assert a.shape == (2, 20, remocap.num_joints, 3) and np.isfinite(a).all()
    alone = ReactionSampler(model, fast, device="cpu").run(actor, seed=4).run_to_end()[0]
    np.testing.assert_allclose(alone, a[1], atol=1e-5)   # variation k = seed + k run alone
    off = ReactionSampler(model, replace(fast, guidance=0.0), device="cpu").run(actor, variations=2, seed=3).run_to_end()
    assert 0 < np.abs(off - a).max() < 1e-2   # the release's guidance acts, weakly
    # hands sit on the generated wrists: the wrist slot is the network's (near-zero) wrist output
    wrist = a[:, :, remocap.index("LeftHand")]
    assert np.linalg.norm(a[:, :, remocap.index("LeftHandPinky1")] - wrist, axis=-1).max() < 1.0
    # the release's guidance needs an official model; our ReMoS cannot be built as one
    from model_core.config import load_config
    from model_core.model import ReMoS
    with pytest.raises(ValueError, match="official family"):
        ReactionSampler(ReMoS.from_config(load_config("cpu"), preset("cmu")), fast, device="cpu")
    with pytest.raises(ValueError, match="cannot be trained"):
        ReMoS.from_config(model.config, remocap)


def test_generate_cli_with_a_cmu_actor(converted, cmu_pair_dir, tmp_path):
    out = tmp_path / "reactor.bvh"
    assert cli(["generate", "--model", str(converted), "--actor", str(cmu_pair_dir / "a.bvh"),
                "--out", str(out), "--quality", "best", "--set", "sampler.steps=3"]) == 0
    from model_core.motion.bvh import read_bvh
    motion = read_bvh(out)
    assert motion.num_frames == 304 and "LThumbEnd" in motion.skeleton.names
    npz = tmp_path / "reactor.npz"
    assert cli(["generate", "--model", str(converted), "--actor", str(cmu_pair_dir / "a.bvh"),
                "--out", str(npz), "--quality", "best", "--set", "sampler.steps=3"]) == 0
    with np.load(npz) as data:
        assert data["positions"].shape == (1, 304, preset("remocap").num_joints, 3)


def test_install_model_converts_the_two_release_files_or_copies_a_checkpoint(release, converted, tmp_path):
    from model_core.official.importer import install_model

    folder = tmp_path / "models"
    exp = tmp_path / "exp_35_model_DiffusionTransformer_batchsize_64_frames_20_"
    exp.mkdir()
    hand = exp / f"{exp.name}000700.p"
    hand.write_bytes(release["hand"].read_bytes())
    (exp / f"{exp.name}args.args").write_text(json.dumps({"num_head_hands": 2}))
    first = install_model([hand, release["body"]], folder, log=lambda m: None)  # any order
    assert first == folder / "remos_lindyhop.pt"
    model = load_checkpoint(first)
    assert (model.body.spec.num_heads, model.hand.spec.num_heads) == (4, 2)  # the hand run's args beside it
    second = install_model([converted], folder)   # same name as the first: never overwritten
    assert second.name == "remos_lindyhop_2.pt" and second.read_bytes() == converted.read_bytes()
    assert load_checkpoint(first).hand.spec.num_heads == 2
    with pytest.raises(OfficialImportError, match="one body and one hand"):
        install_model([release["body"], release["body"]], folder)
    with pytest.raises(OfficialImportError, match="two released .p files"):
        install_model([release["body"]], folder)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(OfficialImportError, match="not a readable"):
        install_model([broken], folder)
    assert sorted(p.name for p in folder.iterdir()) == ["remos_lindyhop.pt", "remos_lindyhop_2.pt"]


@pytest.mark.slow
def test_evaluate_runs_on_a_converted_checkpoint(converted, cmu_pair_dir, tmp_path, capsys):
    """evaluate takes the converted file like any checkpoint (ReMoCap-skeleton pairs: the CMU
    take mapped onto remocap, as ReMoCap itself is not available here)."""
    from model_core.motion.bvh import joint_positions_for, read_bvh
    from model_core.motion.dataset import save_pair_npz
    from model_core.motion.resample import sample_at
    from model_core.rig.skeleton_map import map_positions

    cmu, remocap = preset("cmu"), preset("remocap")
    people = [joint_positions_for(cmu, read_bvh(cmu_pair_dir / f), 0.0564)[1:] for f in ("a.bvh", "b.bvh")]
    at20 = np.arange(0, people[0].shape[0] - 1, 6.0)
    save_pair_npz(tmp_path / "pair.npz", *(map_positions(sample_at(p, at20), cmu, remocap) for p in people),
                  20.0, remocap)
    data = tmp_path / "data.toml"
    data.write_text(f'[data]\nformat = "npz"\nroot = "{tmp_path / "pair.npz"}"\nskeleton = "remocap"\n'
                    'fps = 20.0\nwindow = 20\nholdout_fraction = 0.5\nholdout_start = 0.5\n')
    assert cli(["evaluate", "--checkpoint", str(converted), "--data", str(data), "--allow-split-mismatch",
                "--skip-ddpm", "--ddim-steps", "2", "--samples", "2", "--max-windows", "2",
                "--feature-steps", "5", "--features", str(tmp_path / "feats"), "--ablation-sampler", "ddim"]) == 0
    table = capsys.readouterr().out
    assert "ReMoS DDIM-2" in table and "remocap / 20 / 20" in table
