"""The CLI's BVH output is read back by Blender's own BVH importer (bpy.ops.import_anim.bvh) and
shows the reactor the pipeline generated, on the actor file's hierarchy and units."""
from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from bvh_variants import cmu_six_channel_cm, numbered_bvh, studio_bvh  # noqa: E402

from model_core.cli import generate  # noqa: E402
from model_core.motion.bvh import read_bvh, write_bvh  # noqa: E402
from model_core.skeleton import preset  # noqa: E402
from remos_blender import rig_mapping, scene_io  # noqa: E402

SKEL = preset("cmu")


def _imported_joints(path: Path, unit: float, frames: int) -> tuple[np.ndarray, dict[str, str]]:
    """Model joints (model space, metres) of a BVH as Blender's importer animates it, and the
    joints the add-on's mapping finds on bones of their own."""
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=unit, frame_start=1, update_scene_fps=True,
                            update_scene_duration=True)
    [obj] = set(bpy.data.objects) - before
    mapping = rig_mapping.resolve_mapping(obj, SKEL)
    assert not mapping.missing_required, mapping.missing_required
    world = scene_io.read_joint_tracks(bpy.context, obj, mapping, SKEL, 1, frames)
    heads = {j: b for j, b in mapping.joint_to_bone.items() if j not in mapping.tail_joints}
    return scene_io.to_model_space(world, bpy.context.scene), heads


VARIANTS = {  # name -> (make the actor file from the CMU take, its metres per unit)
    "cmu": (lambda m: m, 0.0564),
    "six_channel_cm": (cmu_six_channel_cm, 0.01),
    "studio_UpperArm_L_6ch_cm": (studio_bvh, 0.01),
    "numbered_b00_b30": (numbered_bvh, 0.0564),
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_blender_imports_the_cli_bvh(scene, cmu_pair_dir, random_checkpoint, tmp_path, variant):
    """Any of these files goes through the CLI; the reactor BVH has the file's joint names, OFFSETs
    and channel layout, and Blender's importer shows the pipeline's joints on it."""
    make, unit = VARIANTS[variant]
    clip = tmp_path / "actor.bvh"
    write_bvh(clip, make(read_bvh(cmu_pair_dir / "a.bvh")))
    source = read_bvh(clip)   # as the file lists its joints
    args = generate.parser().parse_args(["--actor", str(clip), "--out", str(tmp_path / "r.bvh"), "--model",
                                         str(random_checkpoint), "--set", "sampler.steps=1", "--device", "cpu"])
    results, actor, skel = generate.reaction(args)
    assert not actor.mapping.missing_required
    [path] = generate.write_result(args.out, results, actor, skel, 0)
    out = read_bvh(path)
    assert out.skeleton.names == source.skeleton.names and out.skeleton.channels == source.skeleton.channels
    np.testing.assert_array_equal(out.skeleton.offsets, source.skeleton.offsets)
    assert out.num_frames == source.num_frames and out.frame_time == pytest.approx(source.frame_time)

    frames = min(40, source.num_frames)
    got, on_bones = _imported_joints(path, unit, frames)
    want = results[0][:frames]
    cli = actor.mapping
    own = [j for j, n in enumerate(SKEL.joint_names)   # the joints both mappings read from the same file joint
           if n not in cli.tail_joints and on_bones.get(n, "") == cli.joint_to_bone.get(n)]
    assert len(own) >= 17, [SKEL.joint_names[j] for j in own]
    # every bone of the file that runs between two model joints points where the pipeline's does
    # (branches off a joint with several children, e.g. the thighs off a pelvis without hip joints,
    # are carried rigidly by that joint: they can only follow approximately)
    sk = source.skeleton
    kids = {n: [c for c, p in zip(sk.names, sk.parents) if p >= 0 and sk.names[p] == n] for n in sk.names}
    file_parent = {n: sk.names[p] for n, p in zip(sk.names, sk.parents) if p >= 0}
    names = {j: actor.mapping.joint_to_bone[SKEL.joint_names[j]] for j in own}
    segments = [(a, b) for a in own for b in own if file_parent.get(names[b]) == names[a]
                and len(kids[names[a]]) == 1 and np.linalg.norm(want[:, b] - want[:, a], axis=-1).min() > 1e-6]
    assert len(segments) >= 10
    worst = max(float(np.degrees(np.arccos(np.clip(np.einsum("fi,fi->f", *(
        (x[:, b] - x[:, a]) / np.linalg.norm(x[:, b] - x[:, a], axis=-1, keepdims=True) for x in (got, want))),
        -1.0, 1.0))).max()) for a, b in segments)
    gap = np.linalg.norm(got[:, own] - want[:, own], axis=-1).max()
    print(f"\n{variant}: {len(own)} joints on the file's own, Blender's import of the CLI BVH vs the pipeline: "
          f"bones {worst:.4f} deg, joints {gap * 1000:.3f} mm at most")
    assert worst < 0.1
    if set(cli.joint_to_bone) == set(SKEL.joint_names):  # a file with every model joint: positions too (a
        assert gap < 1e-3                                # rigid pelvis or chest carries its branches only roughly)
