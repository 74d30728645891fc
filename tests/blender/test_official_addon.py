"""The authors' released networks in the add-on: Add model... with the two .p files, and a
converted checkpoint's output (CMU actor in, remocap skeleton out) baked onto Mixamo- and
Rigify-like rigs with all five fingers moving."""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import pytest

import rigs
from model_core.skeleton import preset
from remos_blender import bake, preferences, scene_io
from remos_blender.rig_mapping import finger_chains, resolve_mapping

COMPAT = Path(__file__).resolve().parents[2].parent / "shared" / "official_compat"
REMOCAP = preset("remocap")
FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


class NotAWeight:
    """Anything a weights-only load must refuse."""


@pytest.fixture(scope="module")
def release(tmp_path_factory) -> Path:
    """The reduced official state dicts stored as the release stores them, in one folder."""
    import torch

    if not (COMPAT / "body_state_dict_reduced.pt").exists():
        pytest.skip(f"official test vectors not found at {COMPAT} (../shared is absent in a fresh clone)")
    folder = tmp_path_factory.mktemp("release")
    for kind, name in (("body", "exp_4_body_000600.p"), ("hand", "exp_35_hand_000700.p")):
        state = torch.load(COMPAT / f"{kind}_state_dict_reduced.pt", weights_only=True)
        torch.save({"model_pose": state}, folder / name)
    torch.save({"model_pose": state, "code": NotAWeight()}, folder / "evil.p")
    return folder


@pytest.fixture
def models(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "models"
    monkeypatch.setattr(preferences, "model_folder", lambda create=False: folder)
    return folder


def test_add_model_converts_the_release_files(scene, release, models):
    assert bpy.ops.remos.add_model(directory=str(release), files=[
        {"name": "exp_35_hand_000700.p"}, {"name": "exp_4_body_000600.p"}]) == {"FINISHED"}
    converted = models / "remos_lindyhop.pt"
    assert converted.is_file() and scene.remos.checkpoint == str(converted)
    from model_core.checkpoint import describe_checkpoint
    info = describe_checkpoint(converted)
    assert info["family"] == "official" and info["skeleton"] == "remocap"
    # a converted file can be added as it is (a copy, under a free name)
    assert bpy.ops.remos.add_model(filepath=str(converted)) == {"FINISHED"}
    assert (models / "remos_lindyhop_2.pt").read_bytes() == converted.read_bytes()
    assert "remos_lindyhop_2.pt" in preferences.addon_prefs().install_result


def test_add_model_refuses_pickled_code_and_writes_nothing(scene, release, models):
    with pytest.raises(RuntimeError, match="pickled Python objects"):
        bpy.ops.remos.add_model(directory=str(release), files=[{"name": "evil.p"}, {"name": "exp_35_hand_000700.p"}])
    with pytest.raises(RuntimeError, match="two released .p files"):
        bpy.ops.remos.add_model(directory=str(release), files=[{"name": "exp_4_body_000600.p"}])
    assert not models.exists() or not any(models.iterdir())


def _finger_bones(obj, mapping) -> list[str]:
    names = [b.name for b in obj.data.bones]
    return [names[b] for chain in finger_chains(obj, mapping) for b in chain.bones]


def test_converted_model_output_bakes_moving_fingers(scene, release, models, cmu_pair_dir, tmp_path):
    """import-official, then generate from the CMU actor, then bake onto Mixamo and Rigify rigs."""
    from model_core.__main__ import main as cli
    from model_core.normalization import zup_from_yup

    converted = tmp_path / "converted.pt"
    assert cli(["import-official", "--body", str(release / "exp_4_body_000600.p"),
                "--hands", str(release / "exp_35_hand_000700.p"), "--out", str(converted)]) == 0
    out = tmp_path / "reactor.npz"
    assert cli(["generate", "--model", str(converted), "--actor", str(cmu_pair_dir / "a.bvh"),
                "--out", str(out), "--quality", "best", "--set", "sampler.steps=3"]) == 0
    assert cli(["generate", "--model", str(converted), "--actor", str(cmu_pair_dir / "a.bvh"),
                "--out", str(tmp_path / "reactor.bvh"), "--quality", "best", "--set", "sampler.steps=3"]) == 0
    with np.load(out) as data:
        joints = zup_from_yup(data["positions"][0][::4])     # (F, 49, 3) Blender world
    assert joints.shape[1] == REMOCAP.num_joints
    first = 1
    for builder in (rigs.build_mixamo_rig, rigs.build_rigify_rig):
        rig = builder(builder.__name__, location=(0.0, 2.0, 0.0))
        mapping = resolve_mapping(rig, REMOCAP)
        assert not mapping.missing_required
        chains = finger_chains(rig, mapping)
        assert {(c.side, c.finger) for c in chains} == {(s, f.lower()) for s in ("left", "right") for f in FINGERS}
        bake.assign_result(rig, bake.bake_reaction(rig, joints, mapping, REMOCAP, first, "official"))
        back = scene_io.read_joint_tracks(bpy.context, rig, mapping, REMOCAP, first, first + len(joints) - 1)
        # every finger bone moves over the clip (its world direction changes)
        ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
        dirs = []
        for f in range(first, first + len(joints)):
            scene.frame_set(f)
            ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
            dirs.append([np.array((ev.matrix_world.to_3x3() @ ev.pose.bones[b].vector).normalized())
                         for b in _finger_bones(rig, mapping)])
        dirs = np.array(dirs)                                 # (F, bones, 3)
        swing = np.degrees(np.arccos(np.clip(np.einsum("bi,fbi->fb", dirs[0], dirs), -1, 1))).max(axis=0)
        assert (swing > 5.0).all(), dict(zip(_finger_bones(rig, mapping), swing.round(1)))
        # each finger's base bone points along the model's base -> tip direction (< 10 deg)
        for side in ("Left", "Right"):
            for finger in FINGERS:
                i, j = REMOCAP.index(f"{side}Hand{finger}1"), REMOCAP.index(f"{side}Hand{finger}3End")
                chain = next(c for c in chains if c.side == side.lower() and c.finger == finger.lower())
                bone = [b.name for b in rig.data.bones][chain.bones[0]]
                want = joints[:, j] - joints[:, i]
                want /= np.linalg.norm(want, axis=-1, keepdims=True)
                got = []
                for f in range(first, first + len(joints)):
                    scene.frame_set(f)
                    ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
                    got.append(np.array((ev.matrix_world.to_3x3() @ ev.pose.bones[bone].vector).normalized()))
                err = np.degrees(np.arccos(np.clip(np.einsum("fi,fi->f", want, np.array(got)), -1, 1)))
                assert err.mean() < 10.0, (builder.__name__, side, finger, err.round(1))
        assert np.isfinite(back).all()


@pytest.mark.parametrize("actor_builder", [rigs.build_mixamo_rig, rigs.build_cmu_rig], ids=["mixamo", "cmu"])
def test_generate_reaction_in_blender_with_a_converted_model(scene, release, models, actor_builder):
    """The panel's Generate reaction on a converted official model: a five-finger Mixamo actor,
    and a CMU-named actor rig (no finger chains) onto a Rigify reactor."""
    assert bpy.ops.remos.add_model(directory=str(release), files=[
        {"name": "exp_4_body_000600.p"}, {"name": "exp_35_hand_000700.p"}]) == {"FINISHED"}
    s = scene.remos
    s.quality, s.steps, s.seed, s.variations, s.device = "BEST", 3, 1, 1, "CPU"
    actor = actor_builder("Actor")
    rigs.key_actor_motion(actor, [1, 24])
    reactor = rigs.build_rigify_rig("Reactor", location=(0.0, 1.2, 0.0))
    s.actor, s.reactor = actor, reactor
    from remos_blender import model_bridge
    missing = [j for j in resolve_mapping(actor, REMOCAP).missing_optional if "Pinky" in j]
    assert bool(missing) == (actor_builder is rigs.build_cmu_rig)   # the CMU rig has no pinky
    plan = model_bridge.prepare(bpy.context, model_bridge.Request.from_scene(scene))
    plan.release()                     # only its inputs are read: torch's thread count goes back
    fed = plan.inputs.actor            # the actor joints the model sees (model space, remocap)
    for side in ("Left", "Right"):     # both rigs give hand-sized hands (CMU: from the template)
        wrist = fed[:, REMOCAP.index(f"{side}Hand")]
        reach = np.linalg.norm(fed[:, REMOCAP.index(f"{side}HandMiddle3End")] - wrist, axis=-1)
        assert (reach > 0.05).all() and (reach < 0.4).all(), reach
    assert bpy.ops.remos.generate_reaction() == {"FINISHED"}, s.status
    mapping = resolve_mapping(reactor, REMOCAP)
    scene.frame_set(1)
    first = {b: reactor.pose.bones[b].matrix.copy() for b in _finger_bones(reactor, mapping)}
    scene.frame_set(20)
    moved = [b for b in first if (reactor.pose.bones[b].matrix.to_quaternion().rotation_difference(
        first[b].to_quaternion()).angle > 0.02)]
    assert len(moved) == len(first) == 30
