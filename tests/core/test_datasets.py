"""Pair datasets: formats, honest splits, augmentation, statistics, errors; the 3DPW loader."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from model_core.config import ConfigError, DataConfig, load_config
from model_core.motion.dataset import (
    DataError, build_datasets, load_pair_npz, mirror_positions, rotate_yaw, save_pair_npz,
)
from model_core.motion.somof import SOMOF_JOINTS, load_somof_raw, somof_windows
from model_core.skeleton import preset

CMU = preset("cmu")


def _cmu_cfg(cmu_pair_dir, **kw) -> DataConfig:
    return replace(load_config("cmu_starter").data, root=str(cmu_pair_dir.parent), **kw)


def _bone_lengths(body: np.ndarray, hands: np.ndarray, skel) -> np.ndarray:
    """Body bone lengths and hand-joint-to-own-wrist distances, (N, B)."""
    bones = skel.body_bones
    body_len = np.linalg.norm(body[:, bones[:, 0]] - body[:, bones[:, 1]], axis=-1)
    return np.concatenate([body_len, np.linalg.norm(hands, axis=-1)], axis=1)


def _static_pose(skel, seed: int = 0) -> np.ndarray:
    """A human-sized pose facing +Z with its left on +X (enough for the canonical frame)."""
    rng = np.random.default_rng(seed)
    pose = rng.uniform([-0.3, 0.0, -0.1], [0.3, 1.7, 0.1], size=(skel.num_joints, 3))
    pose[skel.index(skel.root)] = [0.0, 1.0, 0.0]
    pose[skel.index(skel.left_hip)], pose[skel.index(skel.right_hip)] = [0.1, 0.9, 0.0], [-0.1, 0.9, 0.0]
    pose[skel.index(skel.left_shoulder)] = [0.2, 1.45, 0.0]
    pose[skel.index(skel.right_shoulder)] = [-0.2, 1.45, 0.0]
    return pose


def _marker_take(tmp_path, frames: int = 400, fps: float = 120.0):
    """A static actor and a reactor sliding 1 mm per frame along X: its model X tells the frame."""
    pose = _static_pose(CMU)
    actor = np.repeat(pose[None], frames, 0)
    reactor = actor + np.array([2.0, 0.0, 1.5])
    reactor[:, :, 0] += 0.001 * np.arange(frames)[:, None]
    save_pair_npz(tmp_path / "take.npz", actor, reactor, fps, CMU)
    return DataConfig(format="npz", root=str(tmp_path), skeleton="cmu", fps=30.0, window=16,
                      stride=2, holdout_start=0.4, holdout_fraction=0.3, drop_first_frame=False,
                      mirror=False, swap_roles=False, yaw=False, time_warp=0.2)


def _frames_seen(sample) -> np.ndarray:
    x = sample["reactor_body"][:, CMU.body_names.index("Hips"), 0].double().numpy()
    return (x - 2.0) / 0.001


def test_cmu_starter_windows_have_the_contract_shapes(cmu_pair_dir):
    train, val = build_datasets(_cmu_cfg(cmu_pair_dir), CMU)
    assert (len(train), len(val)) == (106, 4)
    item = train[0]
    assert set(item) == {"actor_body", "actor_hands", "reactor_body", "reactor_hands", "actor_root",
                         "actor_present"}
    assert float(item["actor_present"]) == 1.0
    assert item["actor_root"].shape == (24, 3) and float(item["actor_root"][0].abs().max()) == 0.0
    assert item["actor_body"].shape == (24, 25, 3) and item["reactor_hands"].shape == (24, 6, 3)
    assert all(v.dtype == torch.float32 for v in item.values())
    # Normalized: actor root at the origin on every frame; people about 0.8-2 m apart.
    v = val[0]
    np.testing.assert_allclose(v["actor_body"][:, 0].numpy(), 0.0, atol=1e-6)
    gap = np.linalg.norm(v["reactor_body"][:, 0].numpy(), axis=-1)
    assert 0.5 < gap.min() and gap.max() < 2.5
    batch = next(iter(torch.utils.data.DataLoader(train, batch_size=8, shuffle=True)))
    assert batch["actor_body"].shape == (8, 24, 25, 3)


def test_time_holdout_never_leaks_frames_even_with_time_warp(tmp_path):
    cfg = _marker_take(tmp_path)
    train, val = build_datasets(cfg, CMU)
    h0, h1 = 160, 280  # round(0.4 * 400), round(0.7 * 400)
    torch.manual_seed(0)
    seen_train = np.concatenate([_frames_seen(train[i]) for i in range(len(train)) for _ in range(3)])
    seen_val = np.concatenate([_frames_seen(val[i]) for i in range(len(val))])
    # A fractional frame f reads frames floor(f) and ceil(f).
    assert not np.any((np.ceil(seen_train - 1e-3) >= h0) & (np.floor(seen_train + 1e-3) < h1))
    assert seen_val.min() >= h0 - 1e-3 and seen_val.max() <= h1 - 1 + 1e-3
    assert seen_train.max() > h1 and seen_train.min() < 1e-3  # both sides are used
    # Time warp really changes the speed; validation runs at the plain 4 source frames/frame.
    speeds = [np.diff(_frames_seen(train[i])).mean() / 4.0 for i in range(len(train))]
    assert min(speeds) < 0.97 and max(speeds) > 1.03 and 0.8 - 1e-3 <= min(speeds)
    assert np.allclose(np.diff(_frames_seen(val[0])), 4.0, atol=1e-2)
    # [0, 160) and [280, 400) at 4 phases, stride 2 (8 source frames): 52 + 32; val 8.
    assert (len(train), len(val)) == (84, 8)


def test_windows_holdout_is_disjoint_in_frames(tmp_path):
    cfg = replace(_marker_take(tmp_path, frames=600), holdout="windows", holdout_fraction=0.2)
    train, val = build_datasets(cfg, CMU)
    torch.manual_seed(1)
    assert len(val) == 2  # 600 frames / 61-frame blocks = 9 blocks, 20 % -> 2
    held = set()
    for i in range(len(val)):
        f = np.round(_frames_seen(val[i])).astype(int)
        held |= set(range(f.min(), f.max() + 1))
    assert len(held) == 2 * 61
    used = set()
    for i in range(len(train)):
        for _ in range(2):
            f = _frames_seen(train[i])
            used |= set(np.floor(f + 1e-3).astype(int)) | set(np.ceil(f - 1e-3).astype(int))
    assert not used & held and len(used) > 300


def test_decimation_phases_multiply_training_windows(tmp_path):
    cfg = _marker_take(tmp_path)
    train, _ = build_datasets(cfg, CMU)
    starts = sorted({round(train.info(i)["start_s"] * 120.0) % 4 for i in range(len(train))})
    assert starts == [0, 1, 2, 3]
    half, _ = build_datasets(replace(cfg, fps=60.0, window=31), CMU)  # 2x decimation: 2 phases
    assert sorted({round(half.info(i)["start_s"] * 120.0) % 2 for i in range(len(half))}) == [0, 1]


def test_swap_doubles_the_count_and_swaps_roles(cmu_pair_dir):
    one, one_val = build_datasets(_cmu_cfg(cmu_pair_dir, swap_roles=False), CMU)
    two, two_val = build_datasets(_cmu_cfg(cmu_pair_dir, swap_roles=True), CMU)
    assert len(two) == 2 * len(one) and len(two_val) == 2 * len(one_val)
    a, b = two.world_window(0)
    b2, a2 = two.world_window(1)
    assert two.info(1)["swapped"] and not two.info(0)["swapped"]
    np.testing.assert_array_equal(a, a2)
    np.testing.assert_array_equal(b, b2)


def test_mirror_and_yaw_keep_bone_lengths(cmu_pair_dir):
    train, _ = build_datasets(_cmu_cfg(cmu_pair_dir, time_warp=0.0), CMU)
    actor, _ = train.world_window(5)
    # Direct: mirroring maps each bone onto its mirror twin, twice is the identity.
    mirrored = mirror_positions(actor, CMU)
    np.testing.assert_allclose(mirror_positions(mirrored, CMU), actor)
    perm = CMU.mirror_permutation
    for child, parent in enumerate(CMU.parents):
        if parent < 0:
            continue
        np.testing.assert_allclose(np.linalg.norm(mirrored[:, child] - mirrored[:, parent], axis=-1),
                                   np.linalg.norm(actor[:, perm[child]] - actor[:, perm[parent]], axis=-1),
                                   atol=1e-12)
    turned = rotate_yaw(actor, 0.7)
    np.testing.assert_allclose(np.linalg.norm(turned[:, 1:] - turned[:, [p for p in CMU.parents[1:]]], axis=-1),
                               np.linalg.norm(actor[:, 1:] - actor[:, [p for p in CMU.parents[1:]]], axis=-1))
    # Through the dataset: every draw keeps each bone's length or its mirror twin's.
    train.augment = False
    plain = train[5]
    ref = _bone_lengths(plain["actor_body"].numpy(), plain["actor_hands"].numpy(), CMU)
    body_perm = np.array([CMU.body_names.index(CMU.joint_names[perm[CMU.index(n)]]) for n in CMU.body_names])
    bones = CMU.body_bones
    twin = [next(k for k, (c, p) in enumerate(bones) if c == body_perm[bc] and p == body_perm[bp])
            for bc, bp in bones]
    hand_twin = [CMU.hand_names.index(CMU.joint_names[perm[CMU.index(n)]]) for n in CMU.hand_names]
    ref_mirror = np.concatenate([ref[:, twin], ref[:, len(bones):][:, hand_twin]], axis=1)
    train.augment = True
    torch.manual_seed(2)
    changed, mirrored_draws = 0, 0
    for _ in range(12):
        s = train[5]
        got = _bone_lengths(s["actor_body"].numpy(), s["actor_hands"].numpy(), CMU)
        same, swapped = np.allclose(got, ref, atol=1e-5), np.allclose(got, ref_mirror, atol=1e-5)
        assert same or swapped
        mirrored_draws += swapped and not same
        changed += not np.allclose(s["actor_body"].numpy(), plain["actor_body"].numpy(), atol=1e-4)
    assert changed == 12 and 0 < mirrored_draws < 12


def test_fit_stats_on_train_only(cmu_pair_dir):
    train, val = build_datasets(_cmu_cfg(cmu_pair_dir), CMU)
    body, hand = train.fit_stats()
    assert body.mean.shape == (25, 3) and hand.std.shape == (6, 3)
    assert abs(body.mean[CMU.body_names.index("Hips")]).max() < 1.0  # pooled actor + reactor
    assert (hand.std > 0).all() and (hand.std < 0.2).all()  # hand joints stay near their wrist
    with pytest.raises(DataError, match="training split"):
        val.fit_stats()


def test_npz_round_trip_and_format(tmp_path, cmu_pair_dir):
    train, _ = build_datasets(_cmu_cfg(cmu_pair_dir), CMU)
    actor, reactor = train.world_window(0)
    save_pair_npz(tmp_path / "pair.npz", actor, reactor, 30.0, CMU)
    take = load_pair_npz(tmp_path / "pair.npz", CMU)
    np.testing.assert_allclose(take.a, actor, atol=1e-6)
    np.testing.assert_allclose(take.b, reactor, atol=1e-6)
    assert take.fps == 30.0
    # Joints map by name; a skeleton the file cannot serve is refused.
    with pytest.raises(DataError, match="skeleton mismatch"):
        load_pair_npz(tmp_path / "pair.npz", preset("remocap"))
    (tmp_path / "broken.npz").write_bytes(b"not a zip file")
    with pytest.raises(DataError, match="not a readable .npz pair file"):
        load_pair_npz(tmp_path / "broken.npz", CMU)
    np.savez(tmp_path / "partial.npz", actor=actor)
    with pytest.raises(DataError, match=r"missing arrays \['reactor', 'fps', 'skeleton'\]"):
        load_pair_npz(tmp_path / "partial.npz", CMU)
    cfg = DataConfig(format="npz", root=str(tmp_path / "pair.npz"), window=8, stride=1,
                     drop_first_frame=False, holdout_start=0.5, holdout_fraction=0.5)
    train, val = build_datasets(cfg, CMU)
    assert len(train) == 2 * 5 and len(val) == 2 * 5  # 12 + 12 frames at 30 fps, window 8


def test_remocap_layout_loads_the_same_pair(tmp_path, cmu_pair_dir):
    for person, name in (("0", "a.bvh"), ("1", "b.bvh")):
        (tmp_path / "train" / "take1" / person).mkdir(parents=True)
        (tmp_path / "train" / "take1" / person / "motion.bvh").symlink_to(cmu_pair_dir / name)
    cfg = _cmu_cfg(cmu_pair_dir)
    ref, _ = build_datasets(cfg, CMU)
    got, _ = build_datasets(replace(cfg, format="remocap", root=str(tmp_path)), CMU)
    assert len(got) == len(ref)
    np.testing.assert_array_equal(got.world_window(3)[1], ref.world_window(3)[1])
    assert got.info(0)["take"] == "train/take1"
    (tmp_path / "train" / "take2" / "0").mkdir(parents=True)
    (tmp_path / "train" / "take2" / "0" / "motion.bvh").symlink_to(cmu_pair_dir / "a.bvh")
    with pytest.raises(DataError, match=r"take2 has person folders \['0'\]"):
        build_datasets(replace(cfg, format="remocap", root=str(tmp_path)), CMU)


def test_errors_say_what_to_fix(tmp_path, cmu_pair_dir):
    cfg = _cmu_cfg(cmu_pair_dir)
    with pytest.raises(DataError, match="does not exist"):
        build_datasets(replace(cfg, root=str(tmp_path / "nowhere")), CMU)
    with pytest.raises(ConfigError, match="data.format 'fbx' is unknown"):
        build_datasets(replace(cfg, format="fbx"), CMU)
    with pytest.raises(DataError, match="too few frames for one val window"):
        build_datasets(replace(cfg, window=40), CMU)
    with pytest.raises(DataError, match="too few frames for one train window"):
        build_datasets(replace(cfg, window=200), CMU)
    with pytest.raises(DataError, match="bvh_scale"):
        build_datasets(replace(cfg, bvh_scale=1.0), CMU)
    three = tmp_path / "three" / "take"
    three.mkdir(parents=True)
    for name in ("a.bvh", "b.bvh", "c.bvh"):
        (three / name).symlink_to(cmu_pair_dir / "a.bvh")
    with pytest.raises(DataError, match="has 3 BVH file"):
        build_datasets(replace(cfg, root=str(tmp_path / "three")), CMU)
    with pytest.raises(Exception, match="Spine2"):
        build_datasets(cfg, preset("remocap"))


# ---- 3DPW (SoMoF) --------------------------------------------------------------------------
def test_somof_shapes_and_pelvis(somof_json):
    raw = load_somof_raw(somof_json)
    assert raw.shape == (85, 2, 30, 13, 3)
    arr = somof_windows(somof_json, preset("somof"))
    assert arr.shape == (85, 2, 30, 14, 3)
    np.testing.assert_allclose(arr[..., 0, :], 0.5 * (raw[..., 0, :] + raw[..., 1, :]))
    np.testing.assert_array_equal(arr[..., 1:, :], raw)
    assert preset("somof").joint_names[1:] == SOMOF_JOINTS


def test_somof_joint_order_is_what_the_data_shows(somof_json):
    p = load_somof_raw(somof_json).reshape(-1, 30, 13, 3)
    j = {n: i for i, n in enumerate(SOMOF_JOINTS)}

    def dist(a, b):
        return np.linalg.norm(p[:, :, j[a]] - p[:, :, j[b]], axis=-1)

    for side in ("Left", "Right"):  # the rigid bones: constant length in every track
        for a, b in (("Hip", "Knee"), ("Knee", "Ankle"), ("Shoulder", "Elbow"), ("Elbow", "Wrist")):
            assert dist(side + a, side + b).std(axis=1).max() < 1e-6
    assert dist("LeftHip", "RightHip").std(axis=1).max() < 1e-6
    assert dist("Neck", "LeftShoulder").std(axis=1).max() > 1e-3  # the neck is not rigid
    height = p[..., 1].mean(axis=(0, 1))
    assert (height[j["Neck"]] > height[j["LeftShoulder"]] > height[j["LeftElbow"]]
            > height[j["LeftWrist"]] > height[j["LeftKnee"]] > height[j["LeftAnkle"]])
    # Sides: with this labelling the knees bend forward (in front of the hip-ankle line).
    across = p[:, :, j["LeftHip"]] - p[:, :, j["RightHip"]]
    forward = np.cross(across, [0.0, 1.0, 0.0])
    for side in ("Left", "Right"):
        mid = 0.5 * (p[:, :, j[side + "Hip"]] + p[:, :, j[side + "Ankle"]])
        ahead = ((p[:, :, j[side + "Knee"]] - mid) * forward).sum(-1)
        assert (ahead > 0).mean() > 0.99


def test_somof_dataset_holds_out_whole_windows(somof_json):
    cfg = load_config("somof_body").data
    train, val = build_datasets(replace(cfg, root=str(somof_json)), preset("somof"))
    assert (len(train), len(val)) == (136, 34)
    item = val[0]
    assert item["actor_body"].shape == (30, 14, 3) and item["actor_hands"].shape == (30, 0, 3)
    train_takes = {train.info(i)["take"] for i in range(len(train))}
    val_takes = {val.info(i)["take"] for i in range(len(val))}
    assert not train_takes & val_takes and len(train_takes | val_takes) == 85
    body, hand = train.fit_stats()
    assert body.mean.shape == (14, 3) and hand is None
    with pytest.raises(Exception, match="LeftHandIndex1"):
        build_datasets(replace(cfg, root=str(somof_json)), CMU)


def test_somof_bad_file(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps([[[[0.0] * 10]]]))
    with pytest.raises(ValueError, match=r"expected shape \(windows, 2 people, frames, 39\)"):
        load_somof_raw(bad)


def test_time_reverse_plays_both_people_backwards_and_only_when_asked(cmu_pair_dir):
    plain = dict(mirror=False, yaw=False, time_warp=0.0)
    for share, backwards in ((1.0, True), (0.0, False)):
        train, _ = build_datasets(_cmu_cfg(cmu_pair_dir, time_reverse=share, **plain), CMU)
        actor, reactor = train.world_window(7)
        if backwards:
            actor, reactor = actor[::-1].copy(), reactor[::-1].copy()
        want = train._normalize(actor, reactor, 0.0)
        got = train[7]
        for key in ("actor_body", "reactor_body", "reactor_hands", "actor_root"):
            np.testing.assert_allclose(got[key].numpy(), want[key].numpy(), atol=1e-6, err_msg=key)
    # and the reversal shows: the actor's path in its window frame is another one
    forward = build_datasets(_cmu_cfg(cmu_pair_dir, time_reverse=0.0, **plain), CMU)[0][7]["actor_root"]
    reverse = build_datasets(_cmu_cfg(cmu_pair_dir, time_reverse=1.0, **plain), CMU)[0][7]["actor_root"]
    assert not torch.allclose(forward, reverse, atol=1e-3)
    with pytest.raises(ConfigError, match="time_reverse"):
        build_datasets(_cmu_cfg(cmu_pair_dir, time_reverse=1.5), CMU)
