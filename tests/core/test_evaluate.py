"""Feature encoder, baselines and the evaluation pipeline on small synthetic pairs."""
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from model_core.research import metrics as M
from model_core.research.baselines import NearestNeighbour, SamplerPredictor, StaticMeanPose
from model_core.config import ConfigError, DataConfig, config_from_dict
from model_core.research.evaluate import COLUMNS, EvalConfig, evaluate, split_mismatch
from model_core.research.features import (FeatureConfig, FeatureEncoder, FeatureEncoderError, dataset_arrays,
                                 train_feature_encoder)
from model_core.model import ReMoS
from model_core.normalization import to_model, window_frame
from model_core.sampler import ReactionSampler
from model_core.skeleton import preset

SKEL = preset("cmu")
FRAMES = 24


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, 0 * a, s], -1), np.stack([0 * a, 1 + 0 * a, 0 * a], -1),
                     np.stack([-s, 0 * a, c], -1)], -2)


def _person(rng, offsets, frames, start, velocity, facing, skel=SKEL):
    """World joints (frames, J, 3): a rigid-bone tree whose joints swing about Y over time."""
    n = np.arange(frames)
    pos = np.zeros((frames, skel.num_joints, 3))
    pos[:, 0] = start + n[:, None] * velocity
    phase = rng.uniform(0, 2 * np.pi)
    for j in range(1, skel.num_joints):
        p = skel.parents[j]
        angle = facing + 0.4 * np.sin(0.25 * n + phase + j)
        pos[:, j] = pos[:, p] + np.einsum("nij,j->ni", _rot_y(angle), offsets[j])
    return pos


class ListDataset:
    """A dataset of dicts of torch tensors, as `build_datasets` returns."""

    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def synthetic(windows, seed=0, skel=SKEL):
    """Normalized windows of two people with one fixed skeleton and motion drawn from `seed`."""
    offsets = np.random.default_rng(123).normal(scale=0.12, size=(skel.num_joints, 3))
    offsets[:, 1] -= 0.05
    rng = np.random.default_rng(seed)
    items = []
    for _ in range(windows):
        actor = _person(rng, offsets, FRAMES, np.array([0.0, 1.0, 0.0]),
                        rng.normal(scale=0.01, size=3) * [1, 0, 1], 0.0, skel)
        reactor = _person(rng, offsets, FRAMES, np.array([0.3, 1.0, 1.0]),
                          rng.normal(scale=0.01, size=3) * [1, 0, 1], np.pi, skel)
        frame = window_frame(actor, skel)
        ab, ah = to_model(actor, frame, skel)
        rb, rh = to_model(reactor, frame, skel)
        items.append({k: torch.from_numpy(v) for k, v in
                      (("actor_body", ab), ("actor_hands", ah), ("reactor_body", rb), ("reactor_hands", rh))}
                     | {"origin": torch.from_numpy(frame.origin.astype(np.float32)),
                        "yaw": torch.tensor(frame.yaw, dtype=torch.float32)})
    return ListDataset(items)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """These models are tiny: one torch thread is faster, above all on a shared 2-core CPU."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def train_set():
    return synthetic(16, seed=0)


@pytest.fixture(scope="module")
def val_set():
    return synthetic(6, seed=1)


@pytest.fixture(scope="module")
def body_encoder(train_set):
    return train_feature_encoder(train_set, "body", steps=20, seed=3, skeleton="cmu")


def test_dataset_arrays_stack_windows(train_set):
    a = dataset_arrays(train_set)
    assert a["reactor_body"].shape == (16, FRAMES, SKEL.num_body, 3)
    assert a["actor_hands"].shape == (16, FRAMES, SKEL.num_hand, 3) and a["origin"].shape == (16, FRAMES, 3)
    with pytest.raises(ValueError, match="no windows"):
        dataset_arrays(ListDataset([]))


def test_feature_encoder_shapes_determinism_and_round_trip(train_set, body_encoder, tmp_path):
    motions = dataset_arrays(train_set)["reactor_body"]
    f1 = body_encoder.embed(motions)
    assert f1.shape == (16, FeatureConfig().dim) and np.isfinite(f1).all()
    assert np.array_equal(f1, body_encoder.embed(motions))
    again = train_feature_encoder(train_set, "body", steps=20, seed=3, skeleton="cmu")
    assert np.allclose(again.embed(motions), f1, atol=1e-6)  # same seed -> same encoder
    path = tmp_path / "enc.pt"
    body_encoder.save(path)
    loaded = FeatureEncoder.load(path)
    assert np.array_equal(loaded.embed(motions), f1) and loaded.spec == body_encoder.spec
    with pytest.raises(FeatureEncoderError, match="part 'hands'"):
        loaded.check_fits("hands", SKEL.num_hand, "cmu")
    with pytest.raises(ValueError, match=r"\(M, N, 25, 3\)"):
        loaded.embed(motions[..., :5, :])
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(FeatureEncoderError, match="not a readable"):
        FeatureEncoder.load(tmp_path / "bad.pt")
    with pytest.raises(FeatureEncoderError, match="does not exist"):
        FeatureEncoder.load(tmp_path / "missing.pt")


def test_features_separate_real_reactions_from_a_frozen_pose(train_set, val_set, body_encoder):
    real = body_encoder.embed(dataset_arrays(val_set)["reactor_body"])
    other = body_encoder.embed(dataset_arrays(synthetic(6, seed=2))["reactor_body"])
    static = StaticMeanPose(train_set)
    frozen = np.stack([static.predict(a, None)[0][0] for a in dataset_arrays(val_set)["actor_body"]])
    frozen = body_encoder.embed(frozen)
    # Fresh real windows look like real windows; a pose held still does not.
    assert M.frechet_distance(real, other).value < M.frechet_distance(real, frozen).value


def test_hands_encoder_and_missing_hands():
    data = synthetic(8)
    enc = train_feature_encoder(data, "hands", steps=5, seed=0)
    assert enc.embed(dataset_arrays(data)["reactor_hands"]).shape == (8, FeatureConfig().dim)
    with pytest.raises(ValueError, match="'body' or 'hands'"):
        train_feature_encoder(data, "fingers", steps=5, seed=0)


def test_nearest_neighbour_returns_the_exact_training_reactor(train_set):
    nn_ = NearestNeighbour(train_set)
    arrays = dataset_arrays(train_set)
    for i in (0, 7, 15):
        body, hands = nn_.predict(arrays["actor_body"][i], arrays["actor_hands"][i], samples=3)
        assert body.shape == (3, FRAMES, SKEL.num_body, 3) and hands.shape == (3, FRAMES, SKEL.num_hand, 3)
        assert np.array_equal(body[0], arrays["reactor_body"][i]) and np.array_equal(body[2], body[0])
        assert np.array_equal(hands[1], arrays["reactor_hands"][i])
        noisy = arrays["actor_body"][i] + 0.001 * np.random.default_rng(i).normal(size=arrays["actor_body"][i].shape)
        assert nn_.nearest(noisy) == i
    with pytest.raises(ValueError, match="24-frame"):
        nn_.nearest(arrays["actor_body"][0][:10])


def test_static_mean_pose_is_the_training_mean(train_set):
    s = StaticMeanPose(train_set)
    arrays = dataset_arrays(train_set)
    body, hands = s.predict(arrays["actor_body"][0][:10], arrays["actor_hands"][0][:10], samples=2)
    assert body.shape == (2, 10, SKEL.num_body, 3)
    assert np.allclose(body[1, 4], arrays["reactor_body"].mean(axis=(0, 1)), atol=1e-6)
    assert np.allclose(hands[0, 9], arrays["reactor_hands"].mean(axis=(0, 1)), atol=1e-6)


def tiny_model(objective="diffusion", seed=0):
    cfg = config_from_dict({
        "model": {"d_model": 16, "decoder_layers": 1, "encoder_layers": 1, "heads": 2, "ffn": 32, "dropout": 0.0},
        "diffusion": {"steps": 20}, "sampler": {"method": "ddim", "steps": 3},
        "train": {"objective": objective}})
    torch.manual_seed(seed)
    return ReMoS.from_config(cfg, SKEL, fps=30.0, window=FRAMES)


def test_sampler_predictor_on_a_normalized_window_equals_sampling_the_world_clip():
    """The identity-frame round trip: normalized window in -> same reaction as from the world clip."""
    model = tiny_model()
    rng = np.random.default_rng(5)
    offsets = rng.normal(scale=0.12, size=(SKEL.num_joints, 3))
    actor_world = _person(rng, offsets, FRAMES, np.array([2.0, 1.0, -1.0]), np.array([0.01, 0, 0.02]), 0.7)
    frame = window_frame(actor_world, SKEL)
    direct = ReactionSampler(model, device="cpu").run(actor_world, variations=2, seed=11).run_to_end()
    want_body, want_hands = to_model(direct, frame, SKEL)
    ab, ah = to_model(actor_world, frame, SKEL)
    pred = SamplerPredictor(None, device="cpu", model=model)
    body, hands = pred.predict(ab, ah, samples=2, seed=11)
    assert pred.stochastic and pred.label == "DDIM-3"
    assert body.shape == (2, FRAMES, SKEL.num_body, 3) and hands.shape == (2, FRAMES, SKEL.num_hand, 3)
    assert np.allclose(body, want_body, atol=2e-4) and np.allclose(hands, want_hands, atol=2e-4)
    assert not np.allclose(body[0], body[1])  # two seeds, two reactions


def test_regression_predictor_is_deterministic_and_repeats_one_sample():
    pred = SamplerPredictor(None, device="cpu", model=tiny_model("regression"))
    ab, ah, *_ = dataset_arrays(synthetic(1)).values()
    body, _ = pred.predict(ab[0], ah[0], samples=3)
    assert not pred.stochastic and pred.label == "one forward pass"
    assert body.shape[0] == 3 and np.array_equal(body[0], body[2])


def test_evaluate_end_to_end_on_synthetic_pairs(train_set, val_set, body_encoder):
    hands = train_feature_encoder(train_set, "hands", steps=20, seed=3, skeleton="cmu")
    encoders = {"body": body_encoder, "hands": hands}
    # Loose contact rules so that every metric is defined on these few synthetic windows.
    cfg = EvalConfig(samples=2, contact_threshold=2.0, foot_height=10.0, foot_speed=10.0,
                     feature_steps=1, device="cpu")
    train_arrays = dataset_arrays(train_set)
    model = tiny_model()
    predictors = [
        ("ReMoS DDIM-3", SamplerPredictor(None, device="cpu", model=model)),
        ("nearest neighbour", NearestNeighbour(arrays=train_arrays)),
        ("static mean pose", StaticMeanPose(arrays=train_arrays)),
    ]
    logs = []
    report = evaluate(predictors, dataset_arrays(val_set), SKEL, cfg, encoders, logs.append)
    assert [n for n, _ in report.rows] == ["GT", "ReMoS DDIM-3", "nearest neighbour", "static mean pose"]
    assert any("window 6/6" in line for line in logs)
    gt, remos, nn_, static = (r for _, r in report.rows)
    assert gt["windows"] == 6 and np.isfinite(gt["diversity"]) and "mpjpe" not in gt
    assert static["multimodality"] == 0.0 and nn_["multimodality"] == 0.0  # deterministic
    assert remos["multimodality"] > 0.0
    # A held pose keeps its bone lengths (std 0) but averaging poses shortens the bones.
    assert static["bone_std"] == pytest.approx(0.0, abs=1e-6) and static["bone_error"] > 1.0
    for row in (remos, nn_, static):
        for key in ("mpjpe", "mpjpe_hands", "mpjve", "fid_body", "fid_hands", "diversity", "foot_sliding",
                    "bone_error", "bone_std", "hand_contact"):
            assert np.isfinite(row[key]), key
    # GT bones are rigid; the static pose has zero MPJVE error only if GT were still: it is not.
    assert gt["bone_std"] == pytest.approx(0.0, abs=1e-3) and static["mpjve"] > 0.0
    table = report.table()
    assert table.count("\n") == 1 + len(report.rows) and all(h in table for _, h, _ in COLUMNS)
    json.dumps(report.to_dict())
    assert any("Foot sliding" in n and "world frame" in n for n in report.notes)


def test_nearest_neighbour_scores_zero_on_its_own_training_windows(train_set, body_encoder):
    arrays = dataset_arrays(train_set)
    report = evaluate([("nearest neighbour", NearestNeighbour(arrays=arrays))], arrays, SKEL,
                      EvalConfig(samples=1, feature_steps=1, device="cpu"), {"body": body_encoder})
    row = report.row("nearest neighbour")
    assert row["mpjpe"] == 0.0 and row["mpjve"] == 0.0 and row["bone_error"] == 0.0
    assert row["fid_body"] == pytest.approx(0.0, abs=1e-6)
    assert row["diversity"] == pytest.approx(report.row("GT")["diversity"])
    assert "multimodality" not in row  # K = 1: undefined, shown as a dash
    assert "–" in report.table()


def test_body_only_skeleton_has_no_hand_columns_but_wrist_contact():
    somof = preset("somof")
    train, val = dataset_arrays(synthetic(8, 0, somof)), dataset_arrays(synthetic(4, 1, somof))
    assert train["reactor_hands"].shape == (8, FRAMES, 0, 3)
    enc = train_feature_encoder(None, "body", steps=5, seed=0, arrays=train)
    with pytest.raises(ValueError, match="no hands joints"):
        train_feature_encoder(None, "hands", steps=5, seed=0, arrays=train)
    predictors = [("nearest neighbour", NearestNeighbour(arrays=train)), ("static mean pose", StaticMeanPose(arrays=train))]
    report = evaluate(predictors, val, somof, EvalConfig(samples=1, contact_threshold=5.0, feature_steps=1),
                      {"body": enc})
    for _, row in report.rows[1:]:
        assert "fid_hands" not in row and "mpjpe_hands" not in row and np.isfinite(row["hand_contact"])
    assert any("no hand joints" in n for n in report.notes)


def test_split_mismatch_names_the_fields_that_move_the_holdout():
    a = DataConfig()
    assert split_mismatch(a, dataclasses.replace(a, mirror=False, window=64)) == []
    diff = split_mismatch(a, dataclasses.replace(a, holdout_start=0.5))
    assert len(diff) == 1 and "holdout_start" in diff[0]
    assert any("stride" in d for d in split_mismatch(dataclasses.replace(a, holdout="windows"),
                                                     dataclasses.replace(a, holdout="windows", stride=5)))


def test_eval_config_refuses_bad_values():
    with pytest.raises(ConfigError, match="samples"):
        EvalConfig(samples=0)
    with pytest.raises(ConfigError, match="ablation sampler"):
        EvalConfig(ablation_method="euler")


def _toml(sections: dict) -> str:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        return json.dumps(v)
    return "\n".join(f"[{name}]\n" + "\n".join(f"{k} = {value(v)}" for k, v in table.items())
                     for name, table in sections.items()) + "\n"


def test_evaluate_command_on_the_real_cmu_pair(cmu_pair_dir, tmp_path, capsys):
    from model_core.checkpoint import save_checkpoint
    from model_core.config import load_config
    from model_core.research.evaluate import main

    data = dataclasses.asdict(load_config("cmu_starter").data) | {"root": str(cmu_pair_dir.parent)}
    tiny = {"d_model": 16, "decoder_layers": 1, "encoder_layers": 1, "heads": 2, "ffn": 32, "dropout": 0.0}
    paths = {}
    for name, train in (("remos", {}), ("regression", {"objective": "regression", "stages": ["body"]})):
        cfg_path = tmp_path / f"{name}.toml"
        cfg_path.write_text(_toml({"model": tiny, "diffusion": {"steps": 8}, "data": data, "train": train}))
        cfg = load_config(cfg_path)
        torch.manual_seed(0)
        paths[name] = save_checkpoint(tmp_path / f"{name}.pt", ReMoS.from_config(cfg, SKEL))
    out = tmp_path / "docs" / "part.md"
    argv = ["--checkpoint", str(paths["remos"]), "--data", str(tmp_path / "remos.toml"), "--samples", "2",
            "--ddim-steps", "2", "--feature-steps", "20", "--features", str(tmp_path / "feat"),
            "--device", "cpu", "--threads", "1", "--checkpoint-ablation", f"no_diffusion={paths['regression']}",
            "--out", str(out), "--json"]
    threads = torch.get_num_threads()
    assert main(argv) == 0
    assert torch.get_num_threads() == threads
    result = json.loads(capsys.readouterr().out)
    names = [r["method"] for r in result["rows"]]
    # every generation row runs the product's pipeline; the first at the product's settings
    assert names == ["GT", "ReMoS, the product's settings (quality fast: DPMPP2M-5)", "ReMoS DDPM-8",
                     "ReMoS DDIM-2", "nearest neighbour", "w/o diffusion",
                     "static mean pose", "w/o spatial guidance (DDIM-2)"]
    rows = {r["method"]: r for r in result["rows"]}
    assert all(r["windows"] == 4 for r in result["rows"])  # the held-out end of the take, both roles
    nn_ = rows["nearest neighbour"]
    assert 50 < nn_["mpjpe"] < 3000 and nn_["fid_body"] > 0 and nn_["multimodality"] == 0.0
    assert rows["w/o diffusion"]["multimodality"] == 0.0 and rows["ReMoS DDPM-8"]["multimodality"] > 0
    # The body-only regressor is not scored on hands it never learned; the others are.
    assert "fid_hands" not in rows["w/o diffusion"] and "mpjpe_hands" not in rows["w/o diffusion"]
    assert rows["ReMoS DDIM-2"]["fid_hands"] > 0 and rows["static mean pose"]["mpjpe_hands"] > 0
    assert rows["GT"]["foot_sliding"] is not None and rows["GT"]["bone_std"] < 1.0  # rigid BVH bones
    # motion quality next to the GT: a held mean pose does not jitter, the real partner walks
    gt, static = rows["GT"], rows["static mean pose"]
    assert 5 < gt["root_step_max"] < 100 and gt["joint_step_p99"] <= gt["joint_step_max"]
    assert 0 < gt["acceleration"] < 20 and static["acceleration"] < gt["acceleration"]
    assert all(r["floor_max_depth"] is not None for r in result["rows"])
    assert any(re.search(r"holds on \d+% of frames", n) for n in result["notes"])
    text = out.read_text()
    assert "| nearest neighbour |" in text and "Notes:" in text
    assert len(list((tmp_path / "feat").glob("features_cmu_*.pt"))) == 2
    # A second run reuses the saved feature encoders.
    assert main(argv[:-1]) == 0
    assert "loaded from" in capsys.readouterr().err

    # An evaluation split that differs from the training split is refused.
    moved = tmp_path / "moved.toml"
    moved.write_text(_toml({"data": data | {"holdout_start": 0.0}}))
    assert main(["--checkpoint", str(paths["remos"]), "--data", str(moved)]) == 2
    assert "holdout_start" in capsys.readouterr().err
    assert main(["--checkpoint", str(tmp_path / "missing.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_evaluate_adds_a_row_per_reaction_strength(cmu_pair_dir, tmp_path, capsys):
    """--reaction-strengths: one more ReMoS DDIM row per guidance scale, for checkpoints with a
    "no actor" memory; a checkpoint without one is refused with what to do."""
    from model_core.checkpoint import save_checkpoint
    from model_core.config import load_config
    from model_core.research.evaluate import main

    data = dataclasses.asdict(load_config("cmu_starter").data) | {"root": str(cmu_pair_dir.parent)}
    tiny = {"d_model": 16, "decoder_layers": 1, "encoder_layers": 1, "heads": 2, "ffn": 32, "dropout": 0.0}
    paths = {}
    for name, null in (("guided", True), ("plain", False)):
        cfg_path = tmp_path / f"{name}.toml"
        cfg_path.write_text(_toml({"model": tiny | {"null_actor": null}, "diffusion": {"steps": 8}, "data": data}))
        torch.manual_seed(0)
        paths[name] = save_checkpoint(tmp_path / f"{name}.pt", ReMoS.from_config(load_config(cfg_path), SKEL))
    common = ["--data", str(tmp_path / "guided.toml"), "--samples", "2", "--ddim-steps", "2", "--skip-ddpm",
              "--feature-steps", "20", "--features", str(tmp_path / "feat"), "--device", "cpu", "--threads", "1"]
    assert main(["--checkpoint", str(paths["guided"]), "--reaction-strengths", "0,0.5", "--json"] + common) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)["rows"]}
    plain, half = rows["ReMoS DDIM-2"], rows["ReMoS DDIM-2, reaction strength 0.5"]
    assert "ReMoS DDIM-2, reaction strength 0" in rows
    assert half["mpjpe"] != plain["mpjpe"]          # the guidance acts (the same seed otherwise)
    assert main(["--checkpoint", str(paths["plain"]), "--reaction-strengths", "0.5"] + common) == 2
    assert "no 'no actor' memory" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="reaction strengths"):
        EvalConfig(reaction_strengths=(11.0,))


def test_evaluate_prints_its_table_for_the_shipped_starter(cmu_pair_dir, tmp_path, capsys):
    """On its own data config (floor-relative windows, augmented training split): the validation
    windows are the dataset's, and the rows come from the product's pipeline. Few windows, few steps."""
    from model_core.research.evaluate import main

    starter = Path(__file__).resolve().parents[2] / "model_core" / "checkpoints" / "remos_cmu_starter.pt"
    argv = ["--checkpoint", str(starter), "--skip-ddpm", "--samples", "2", "--max-windows", "2",
            "--ddim-steps", "2", "--feature-steps", "20", "--features", str(tmp_path / "feat"),
            "--device", "cpu", "--threads", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = {line.split("|")[1].strip(): line for line in out.splitlines() if line.startswith("| ")}
    assert "ReMoS, the product's settings (quality fast: DPMPP2M-5)" in rows and "ReMoS DDIM-2" in rows
    assert {"GT", "nearest neighbour", "static mean pose", "w/o spatial guidance (DDIM-2)"} <= set(rows)
    product = [c.strip() for c in rows["ReMoS, the product's settings (quality fast: DPMPP2M-5)"].split("|")[2:-1]]
    assert float(product[0]) > 0 and product[-2] == "2"          # MPJPE body measured, on 2 windows
