"""`python -m model_core generate` on the real CMU take with a tiny random-weight checkpoint:
BVH and npz outputs, pins and keyframes, an npz actor, and every bad-input message."""
from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
import torch

from model_core.cli import generate
from model_core.checkpoint import save_checkpoint
from model_core.config import ModelConfig, load_config
from model_core.model import ReMoS
from model_core.pipeline import model_constraints
from model_core.motion.bvh import CMU_UNIT_M, forward_kinematics, joint_positions_for, read_bvh
from model_core.skeleton import Skeleton, preset

SKEL = preset("cmu")


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A real checkpoint (cmu skeleton, 30 fps, window 32) with a tiny random network."""
    torch.manual_seed(0)
    cfg = load_config("cpu")
    cfg = dataclasses.replace(cfg, model=ModelConfig(d_model=16, decoder_layers=1, encoder_layers=1,
                                                     heads=2, ffn=32, dropout=0.0))
    model = ReMoS.from_config(cfg, SKEL, fps=30.0, window=32)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", model)


@pytest.fixture(scope="module")
def runs(cmu_pair_dir, tiny_checkpoint, tmp_path_factory):
    """One BVH run and one npz run (two variations, the first with the BVH run's seed)."""
    out = tmp_path_factory.mktemp("gen")
    common = ["--actor", str(cmu_pair_dir / "a.bvh"), "--model", str(tiny_checkpoint),
              "--set", "sampler.steps=1", "--seed", "5", "--device", "cpu"]
    assert generate.main(common + ["--out", str(out / "reactor.bvh")]) == 0
    assert generate.main(common + ["--out", str(out / "reactor.npz"), "--variations", "2"]) == 0
    return out


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("...i,...i", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# bones the fit gives the rig's own shape: the hip and shoulder girdles (the rig's rest girdles,
# turned with the sample's pelvis and chest) and the legs (knees bent so the ankles keep the
# sample's floor-plane paths); tests/core/test_retarget_feet.py checks them
RIG_SHAPED = {"LeftUpLeg", "RightUpLeg", "LeftArm", "RightArm", "LeftLeg", "LeftFoot", "RightLeg", "RightFoot"}


def _bone_directions_match(fk: np.ndarray, sampled: np.ndarray, skip=frozenset()) -> tuple[float, int]:
    """Max angle (deg) between each model bone in the BVH's FK and in the samples, and how many bones
    were compared (the 6 CMU joints with zero offsets, e.g. LHipJoint, have no direction; `skip`
    names bones left out)."""
    worst, compared = 0.0, 0
    for j, p in enumerate(SKEL.parents):
        if p < 0 or SKEL.joint_names[j] in skip:
            continue
        a, b = fk[:, j] - fk[:, p], sampled[:, j] - sampled[:, p]
        ok = (np.linalg.norm(a, axis=-1) > 1e-6) & (np.linalg.norm(b, axis=-1) > 1e-2)
        if ok.any():
            worst = max(worst, float(_angles_deg(a[ok], b[ok]).max()))
            compared += 1
    return worst, compared


def test_bvh_output_is_the_actor_skeleton_with_the_sampled_directions(runs, cmu_pair_dir):
    actor, out = read_bvh(cmu_pair_dir / "a.bvh"), read_bvh(runs / "reactor.bvh")
    assert out.skeleton.names == actor.skeleton.names
    assert out.skeleton.channels == actor.skeleton.channels
    np.testing.assert_array_equal(out.skeleton.offsets, actor.skeleton.offsets)
    assert out.num_frames == actor.num_frames == 304
    assert out.frame_time == pytest.approx(actor.frame_time, rel=1e-12)

    sampled = np.load(runs / "reactor.npz")["positions"][0].astype(np.float64)   # same seed, variation 0
    fk = joint_positions_for(SKEL, out, CMU_UNIT_M)
    worst, compared = _bone_directions_match(fk, sampled, RIG_SHAPED)
    assert compared == 16 and worst < 1.0, f"{compared} bones, worst {worst:.3f} deg"
    # the root's ground path where the model put it; with the file's legs, each frame's lowest foot
    # joint stays at its height in the sampled motion (the feet stay on the cleaned-up floor)
    np.testing.assert_allclose(fk[:, 0, [0, 2]], sampled[:, 0, [0, 2]], atol=1e-4)
    feet = SKEL.indices(list(SKEL.feet))
    np.testing.assert_allclose(fk[:, feet, 1].min(axis=1), sampled[:, feet, 1].min(axis=1), atol=1e-4)
    # the reactor is not a copy of the actor
    assert np.abs(fk - joint_positions_for(SKEL, actor, CMU_UNIT_M)).max() > 0.05


def test_npz_output_layout(runs):
    data = np.load(runs / "reactor.npz")
    assert data["positions"].shape == (2, 304, SKEL.num_joints, 3)
    assert data["positions"].dtype == np.float32
    assert float(data["fps"]) == pytest.approx(1 / 0.0083333)
    assert int(data["seed"]) == 5
    assert Skeleton.from_description(json.loads(str(data["skeleton"]))) == SKEL
    assert np.isfinite(data["positions"]).all()
    assert np.abs(data["positions"][0] - data["positions"][1]).max() > 1e-3   # two different samples


def test_pins_and_keyframes_are_honoured(cmu_pair_dir, tiny_checkpoint, tmp_path, capsys):
    partner = cmu_pair_dir / "b.bvh"
    out = tmp_path / "pinned.npz"
    code = generate.main(["--actor", str(cmu_pair_dir / "a.bvh"), "--model", str(tiny_checkpoint),
                          "--set", "sampler.steps=1", "--out", str(out), "--pin", "LeftHand,RightHand",
                          "--keyframes", "40,200", "--reactor-from", str(partner), "--no-cleanup"])  # the sampler's own keys
    err = capsys.readouterr().err
    assert code == 0, err
    got = np.load(out)["positions"][0].astype(np.float64)
    truth = joint_positions_for(SKEL, read_bvh(partner), CMU_UNIT_M)
    hands = SKEL.indices(["LeftHand", "RightHand"])
    pin_err = np.linalg.norm(got[:, hands] - truth[:, hands], axis=-1)
    assert pin_err.max() < 0.01, f"pins off by up to {pin_err.max():.4f} m"
    for frame in (40, 200):
        key_err = np.linalg.norm(got[frame] - truth[frame], axis=-1)
        assert key_err.max() < 0.01, f"keyframe {frame} off by up to {key_err.max():.4f} m"
        # the sampler itself met the key on model frame frame/4: the actor frames after it
        # interpolate model frames frame/4 and frame/4 + 1, so 2*got[f+1] - got[f+2] recovers it
        free = np.setdiff1d(np.arange(SKEL.num_joints), hands)
        recovered = 2 * got[frame + 1, free] - got[frame + 2, free]
        assert np.linalg.norm(recovered - truth[frame, free], axis=-1).max() < 0.01
    free = np.setdiff1d(np.arange(SKEL.num_joints), hands)
    assert np.linalg.norm(got[100, free] - truth[100, free], axis=-1).max() > 0.05   # the rest is generated
    # progress on stderr: stage, step/total, bar, rate, ETA, ending at total/total
    assert re.search(r"body window 1/\d+ 1/(\d+) \[#*\.*\] [\d.]+ step/s ETA \d+:\d\d", err)
    assert re.search(r"hand window (\d+)/\1 (\d+)/\2 \[#+\]", err)


def test_model_rate_constraints(cmu_pair_dir, tiny_checkpoint):
    """What the sampler gets: pins on every model frame at the model frame's time, keys on the
    nearest model frame."""
    partner = cmu_pair_dir / "b.bvh"
    actor = generate.read_clip(cmu_pair_dir / "a.bvh", CMU_UNIT_M, "actor")
    args = generate.parser().parse_args(["--actor", "x.bvh", "--out", "y.npz", "--pin", "RightHand",
                                         "--keyframes", "41", "--reactor-from", str(partner)])
    targets = generate.build_constraints(args, SKEL, actor, CMU_UNIT_M)
    truth = joint_positions_for(SKEL, read_bvh(partner), CMU_UNIT_M)
    c, rh = model_constraints(targets, actor.fps, 30.0), SKEL.index("RightHand")
    assert c.mask.shape == (77, SKEL.num_joints) and c.mask[:, rh].all()
    assert c.mask.sum() == 77 + SKEL.num_joints - 1 and c.mask[10].all()    # frame 41 -> model frame 10
    at = np.arange(77) * (actor.fps / 30.0)                                 # model frame times, in file frames
    lo = np.minimum(np.floor(at).astype(int), 302)
    w = (np.minimum(at, 303) - lo)[:, None]
    pinned = np.arange(77) != 10                                            # the key wins on its frame
    np.testing.assert_allclose(c.positions[pinned, rh], ((1 - w) * truth[lo, rh] + w * truth[lo + 1, rh])[pinned],
                               atol=1e-9)
    np.testing.assert_allclose(c.positions[10], truth[41], atol=1e-9)
    assert targets.mask[:, rh].all() and targets.mask[41].all() and targets.mask.sum() == 304 + SKEL.num_joints - 1


def test_npz_actor_to_bvh_variations(cmu_pair_dir, tiny_checkpoint, tmp_path):
    actor = read_bvh(cmu_pair_dir / "a.bvh")
    positions = joint_positions_for(SKEL, actor, CMU_UNIT_M)[1:61]          # 0.5 s after the calibration pose
    clip = tmp_path / "actor.npz"
    np.savez(clip, positions=positions, fps=actor.fps, skeleton=json.dumps(SKEL.describe()))
    base = tmp_path / "out" / "reactor.bvh"
    assert generate.main(["--actor", str(clip), "--model", str(tiny_checkpoint), "--set", "sampler.steps=1",
                          "--variations", "2", "--out", str(base)]) == 0
    assert not base.exists()
    for k in (1, 2):
        motion = read_bvh(base.with_name(f"reactor_{k}.bvh"))
        assert motion.num_frames == 60 and motion.fps == pytest.approx(actor.fps)
        assert set(SKEL.joint_names) <= set(motion.skeleton.names)
        # bone lengths are the npz actor's first frame
        fk = joint_positions_for(SKEL, motion, 1.0)
        for j, p in enumerate(SKEL.parents[1:], start=1):
            np.testing.assert_allclose(np.linalg.norm(fk[:, j] - fk[:, p], axis=-1),
                                       np.linalg.norm(positions[0, j] - positions[0, p]), atol=1e-6)
    first, second = (forward_kinematics(read_bvh(base.with_name(f"reactor_{k}.bvh"))) for k in (1, 2))
    assert np.abs(first - second).max() > 1e-3


# ---- bad input: exit code 2 and one line that says what to fix -------------------------------
def _fails(capsys, argv) -> str:
    assert generate.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()   # status lines may come first
    assert lines and lines[-1].startswith("generate: error: "), lines
    assert sum("error" in line for line in lines) == 1, lines
    return lines[-1]


def test_errors(cmu_pair_dir, tiny_checkpoint, tmp_path, capsys):
    actor = str(cmu_pair_dir / "a.bvh")
    ck = ["--model", str(tiny_checkpoint)]
    out = ["--out", str(tmp_path / "r.bvh")]

    assert "does not exist" in _fails(capsys, ["--actor", str(tmp_path / "nope.bvh")] + ck + out)

    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    assert "not a readable BVH" in _fails(capsys, ["--actor", str(broken)] + ck + out)

    msg = _fails(capsys, ["--actor", actor, "--mapping", "somof"] + ck + out)
    assert "--mapping somof" in msg and "unknown mapping preset 'somof'" in msg

    msg = _fails(capsys, ["--actor", actor, "--mapping", "rigify"] + ck + out)   # a preset the file does not follow
    assert "--mapping rigify" in msg and "required joint(s) Hips" in msg and "--mapping FILE.json" in msg

    bad_map = tmp_path / "map.json"
    bad_map.write_text('{"LeftForeArm": "LeftElbowo"}')
    msg = _fails(capsys, ["--actor", actor, "--mapping", str(bad_map)] + ck + out)
    assert "has no bone(s) ['LeftElbowo']" in msg

    msg = _fails(capsys, ["--actor", actor, "--keyframes", "10,304", "--reactor-from", actor] + ck + out)
    assert "bad frame numbers [304]" in msg and "0 to 303" in msg
    assert "whole frame numbers" in _fails(capsys, ["--actor", actor, "--keyframes", "ten",
                                                    "--reactor-from", actor] + ck + out)

    renamed = tmp_path / "renamed.bvh"   # a joint no preset names: the mapping finds it by structure
    renamed.write_text((cmu_pair_dir / "a.bvh").read_text().replace("JOINT LeftForeArm", "JOINT LeftElbow"))
    assert generate.main(["--actor", str(renamed), "--set", "sampler.steps=1"] + ck + ["--out", str(tmp_path / "ok.npz")]) == 0
    assert "joints mapped by" in capsys.readouterr().err

    msg = _fails(capsys, ["--actor", actor, "--pin", "LeftHand,LeftPinky", "--reactor-from", actor] + ck + out)
    assert "unknown joint names ['LeftPinky']" in msg
    assert "add --reactor-from FILE" in _fails(capsys, ["--actor", actor, "--pin", "LeftHand"] + ck + out)
    assert "--pin JOINTS or --keyframes FRAMES" in _fails(capsys, ["--actor", actor, "--reactor-from", actor] + ck + out)

    short = tmp_path / "short.npz"
    np.savez(short, positions=joint_positions_for(SKEL, read_bvh(actor), CMU_UNIT_M)[:50], fps=120.0,
             skeleton=json.dumps(SKEL.describe()))
    assert "as long as the actor's" in _fails(capsys, ["--actor", actor, "--pin", "LeftHand",
                                                       "--reactor-from", str(short)] + ck + out)

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    msg = _fails(capsys, ["--actor", actor, "--model", str(junk)] + out)
    assert f"checkpoint {junk}" in msg and "not a readable ReMoS checkpoint" in msg

    assert "must end in .bvh or .npz" in _fails(capsys, ["--actor", actor] + ck + ["--out", str(tmp_path / "r.fbx")])
    assert not list(tmp_path.glob("r.*")), "a failed run must not write output"
    assert (tmp_path / "ok.npz").is_file()


def test_missing_default_checkpoint(cmu_pair_dir, tmp_path, capsys, monkeypatch):
    from model_core import settings
    monkeypatch.setattr(settings, "STARTER", tmp_path / "checkpoints" / "remos_cmu_starter.pt")
    msg = _fails(capsys, ["--actor", str(cmu_pair_dir / "a.bvh"), "--out", str(tmp_path / "r.bvh")])
    assert "--model PATH" in msg and "python -m model_core train" in msg


def test_bvh_units_are_told_from_the_height(cmu_pair_dir, tmp_path):
    text = (cmu_pair_dir / "a.bvh").read_text()
    for old, new in (("LHipJoint", "LeftHipJoint"), ("RHipJoint", "RightHipJoint")):
        text = text.replace(old, new)              # no longer the CMU names: the height decides
    motion = read_bvh(_write(tmp_path / "cmu_like.bvh", text))
    scale, why = generate.guess_bvh_scale(motion)
    assert scale == CMU_UNIT_M and "CMU units" in why
    cm = motion.skeleton.offsets * (CMU_UNIT_M / 0.01)
    scaled = dataclasses.replace(motion, skeleton=dataclasses.replace(motion.skeleton, offsets=cm))
    assert generate.guess_bvh_scale(scaled)[0] == 0.01
    tiny = dataclasses.replace(motion, skeleton=dataclasses.replace(motion.skeleton, offsets=cm * 1e-4))
    with pytest.raises(generate.GenerateError, match="--bvh-scale"):
        generate.guess_bvh_scale(tiny)


def _write(path, text):
    path.write_text(text)
    return path


# ---- BVH files from other studios: units from the first frame, their own layout written back -------
def test_six_channel_centimetre_bvh_round_trip(cmu_pair_dir, tiny_checkpoint, tmp_path, capsys):
    """Every joint with 6 channels, in centimetres: the rest pose collapses, the units come from
    the first frame, and the reactor is written on the file's own hierarchy and channel layout,
    its bones keeping the file's lengths and pointing where the pipeline's joints do."""
    from bvh_variants import cmu_six_channel_cm
    from model_core.motion.bvh import write_bvh
    from model_core.rig.bvh_rig import rest_heads, rest_offsets

    source = cmu_six_channel_cm(read_bvh(cmu_pair_dir / "a.bvh"))
    clip = tmp_path / "studio.bvh"
    write_bvh(clip, source)
    assert np.ptp(rest_heads(source.skeleton, np.zeros_like(source.skeleton.offsets)), axis=0).max() == 0
    args = generate.parser().parse_args(["--actor", str(clip), "--out", str(tmp_path / "r.bvh"), "--model",
                                         str(tiny_checkpoint), "--set", "sampler.steps=1"])
    results, actor, skel = generate.reaction(args)
    assert "0.01 m per BVH unit (first frame's skeleton" in capsys.readouterr().err
    [path] = generate.write_result(args.out, results, actor, skel, 0)
    out = read_bvh(path)
    assert out.skeleton.names == source.skeleton.names and out.skeleton.channels == source.skeleton.channels
    np.testing.assert_array_equal(out.skeleton.offsets, source.skeleton.offsets)
    assert out.num_frames == source.num_frames
    fk = joint_positions_for(SKEL, out, 0.01)
    worst, compared = _bone_directions_match(fk, results[0])
    assert compared == 24 and worst < 0.1, f"{compared} bones, worst {worst:.3f} deg"
    np.testing.assert_allclose(fk, results[0], atol=1e-4)                  # the fitted joints, exactly
    lengths = lambda pos: np.linalg.norm(pos[:, 1:] - pos[:, np.array(SKEL.parents[1:])], axis=-1)
    file_rest = joint_positions_for(SKEL, source, 0.01)[:1]
    np.testing.assert_allclose(lengths(fk), np.broadcast_to(lengths(file_rest), lengths(fk).shape), atol=1e-5)
    np.testing.assert_allclose(rest_offsets(out), rest_offsets(source), atol=1e-9)   # position channels: the bones


def test_implausible_body_height_is_refused_with_the_flag(cmu_pair_dir, tiny_checkpoint, tmp_path, capsys):
    """A CMU file read as metres (a 23 m actor) or as millimetres is refused, naming --bvh-scale."""
    for scale in ("1.0", "0.001"):
        msg = _fails(capsys, ["--actor", str(cmu_pair_dir / "a.bvh"), "--bvh-scale", scale, "--model",
                              str(tiny_checkpoint), "--out", str(tmp_path / "r.bvh")])
        assert "m tall" in msg and "outside the plausible 0.5-2.6 m" in msg and "--bvh-scale" in msg
    assert not list(tmp_path.glob("r.*"))


def test_studio_and_numbered_bvh_map_without_typing(cmu_pair_dir, tiny_checkpoint, tmp_path):
    """The issue's two files: `UpperArm_L`-style names with 6 channels in centimetres, and the CMU
    joints renamed b00..b30, both mapped by --mapping auto (names, then structure), left as left."""
    from bvh_variants import numbered_bvh, studio_bvh
    from model_core.motion.bvh import write_bvh
    from model_core.rig.mapping import joints_from_bones

    cmu = read_bvh(cmu_pair_dir / "a.bvh")
    numbered = numbered_bvh(cmu)
    renamed = dict(zip(cmu.skeleton.names, numbered.skeleton.names))
    for name, motion, want in (("studio", studio_bvh(cmu), {"LeftArm": "UpperArm_L", "RightUpLeg": "UpperLeg_R",
                                                            "Spine1": "Chest", "Neck1": "Neck"}),
                               ("numbered", numbered, {j: renamed[j] for j in ("LeftArm", "RightUpLeg", "Spine1",
                                                                               "LeftHand", "RightFoot")})):
        clip = tmp_path / f"{name}.bvh"
        write_bvh(clip, motion)
        args = generate.parser().parse_args(["--actor", str(clip), "--out", str(tmp_path / f"{name}_r.bvh"),
                                             "--model", str(tiny_checkpoint), "--set", "sampler.steps=1"])
        results, actor, skel = generate.reaction(args)
        mapping = actor.mapping
        assert not mapping.missing_required and {j: mapping.joint_to_bone[j] for j in want} == want, name
        assert results.shape == (1, motion.num_frames, SKEL.num_joints, 3) and np.isfinite(results).all()
        [path] = generate.write_result(args.out, results, actor, skel, 0)
        assert read_bvh(path).skeleton.channels == read_bvh(clip).skeleton.channels
        # the writer is exact on motion the rig can make: the actor's own joints come back as they went in
        own = actor.pick(SKEL)
        [back] = generate.write_result(tmp_path / f"{name}_self.bvh", own[None], actor, skel, 0)
        motion = read_bvh(back)
        index = {n: i for i, n in enumerate(motion.skeleton.names)}
        again = joints_from_bones(forward_kinematics(motion, actor.scale), None, index, mapping, SKEL)
        np.testing.assert_allclose(again, own, atol=1e-6)


def test_root_speed_bound_settings_reach_the_sampler(cmu_pair_dir, tiny_checkpoint, tmp_path):
    """--set sampler.bound_root_speed=false gives the windows' cross-faded positions; a relocation pace
    no cross-fade reaches gives the same; the default bound shortens the random model's wandering root path."""
    common = ["--actor", str(cmu_pair_dir / "a.bvh"), "--out", str(tmp_path / "r.npz"), "--model",
              str(tiny_checkpoint), "--set", "sampler.steps=1", "--seed", "5", "--device", "cpu", "--no-cleanup"]

    def root_path(*extra):
        joints = generate.reaction(generate.parser().parse_args(common + list(extra)))[0][0]
        return joints[:, SKEL.index(SKEL.root)][:, [0, 2]]

    bounded, free = root_path(), root_path("--set", "sampler.bound_root_speed=false")
    np.testing.assert_allclose(root_path("--set", "sampler.relocation_speed=20"), free, atol=1e-6)
    travelled = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=-1).sum()
    assert np.abs(bounded - free).max() > 1e-3 and travelled(bounded) < travelled(free)


# ---- the settings: flags and --set build one GenerationSettings, the configs come from it ------------
def _settings(*argv: str):
    from model_core.settings import GenerationSettings
    args = generate.parser().parse_args(["--actor", "a.bvh", "--out", "r.npz", *argv])
    settings = generate.settings_from(args)
    assert isinstance(settings, GenerationSettings)
    return settings


def test_flags_are_the_panel_settings_with_its_defaults(tiny_checkpoint):
    from model_core.checkpoint import load_checkpoint
    from model_core.settings import GenerationSettings, build_configs

    assert _settings() == GenerationSettings()          # no defaults of the CLI's own
    s = _settings("--model", str(tiny_checkpoint), "--quality", "best", "--seed", "3", "--variations", "2",
                  "--reaction-strength", "0.8", "--no-hand-contact", "--no-cleanup", "--device", "cpu")
    assert s == GenerationSettings(model=str(tiny_checkpoint), quality="best", seed=3, variations=2,
                                   reaction_strength=0.8, hand_contact=False, clean_up=False, device="cpu")
    assert _settings("--set", "reaction_strength=2", "--reaction-strength", "model").reaction_strength is None
    # the old research flags are --set keys; the flags win over --set
    s = _settings("--set", "sampler.steps=1", "--set", "sampler.guidance=0", "--set", "sampler.long_clips=continue",
                  "--set", "sampler.plant_feet=false", "--set", "cleanup.steps=false", "--set", "threads=1",
                  "--set", "seed=9", "--seed", "4", "--set", "sampler.constraint_falloff=3")
    assert s.threads == 1 and s.seed == 4
    cfg = build_configs(s, load_checkpoint(tiny_checkpoint, device="cpu"))
    assert (cfg.sampler.steps, cfg.sampler.guidance, cfg.sampler.long_clips, cfg.sampler.plant_feet) == \
        (1, 0.0, "continue", False)
    assert cfg.sampler.constraint_falloff == 3 and cfg.cleanup.steps is False and cfg.seed == 4


def test_at_most_fifteen_flags_none_alike():
    flags = [o for a in generate.parser()._actions for o in a.option_strings
             if o.startswith("--") and o not in ("--help", "--set")]
    assert len(flags) <= 15, flags
    assert set(flags) == {"--actor", "--out", "--model", "--quality", "--seed", "--variations",
                          "--reaction-strength", "--no-hand-contact", "--no-cleanup", "--device", "--pin",
                          "--keyframes", "--reactor-from", "--mapping", "--bvh-scale"}
    words = [f.removeprefix("--no-").removeprefix("--") for f in flags]
    assert len(set(words)) == len(words)


@pytest.mark.parametrize("argv, needle", [
    (["--out", "r.bvh"], "the following arguments are required: --actor"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--quality", "draft"], "argument --quality: invalid choice: 'draft'"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--reaction-strength", "lots"], "neither a number nor 'model'"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--steps", "5"], "unrecognized arguments: --steps 5"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--set", "sampler.stepz=5"], "sampler has no key 'stepz'"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--set", "threads=-1"], "threads must be a whole number >= 0"),
    (["--actor", "a.bvh", "--out", "r.bvh", "--set", "limits.max_minutes=0"], "limits.max_minutes must be a positive"),
])
def test_usage_errors_are_one_line(capsys, argv, needle):
    assert generate.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("generate: error: ") and needle in err, err


def test_unit_and_mapping_lines_print_once(cmu_pair_dir, tiny_checkpoint, tmp_path, capsys):
    assert generate.main(["--actor", str(cmu_pair_dir / "a.bvh"), "--model", str(tiny_checkpoint), "--out",
                          str(tmp_path / "r.npz"), "--set", "sampler.steps=1", "--device", "cpu"]) == 0
    err = capsys.readouterr().err
    assert err.count("m per BVH unit") == 1 and err.count("joints mapped by") == 1, err
    assert "quality fast (dpmpp2m" in err, err


def test_top_level_help_describes_each_command(capsys):
    from model_core import __main__ as cli
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    for name, text in cli.DESCRIPTIONS.items():
        assert name in cli.COMMANDS and f"{name}  " in out and text in out
    assert set(cli.DESCRIPTIONS) == set(cli.COMMANDS)
    assert "`remos`" in out and "REMOS_DEBUG" in out


def test_debug_is_a_top_level_flag(monkeypatch, capsys):
    from model_core import __main__ as cli

    def broken(_argv):
        raise RuntimeError("deep")
    monkeypatch.setitem(cli.COMMANDS, "generate", broken)
    assert cli.main(["generate"]) == 1 and "rerun with --debug" in capsys.readouterr().err
    with pytest.raises(RuntimeError, match="deep"):
        cli.main(["--debug", "generate"])
    monkeypatch.setenv("REMOS_DEBUG", "1")
    with pytest.raises(RuntimeError, match="deep"):
        cli.main(["generate"])
