"""The CLI's BVH output is read back by Blender's own BVH importer (bpy.ops.import_anim.bvh) and
shows the reactor the pipeline generated, on the actor file's hierarchy and units."""
from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
from bvh_variants import cmu_six_channel_cm  # noqa: E402

from model_core import generate  # noqa: E402
from model_core.motion.bvh import read_bvh, write_bvh  # noqa: E402
from model_core.skeleton import preset  # noqa: E402
from remos_blender import rig_mapping, scene_io  # noqa: E402

SKEL = preset("cmu")


def _imported_joints(path: Path, unit: float, frames: int) -> np.ndarray:
    """Model joints (model space, metres) of a BVH as Blender's importer animates it."""
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=unit, frame_start=1, update_scene_fps=True,
                            update_scene_duration=True)
    [obj] = set(bpy.data.objects) - before
    mapping = rig_mapping.resolve_mapping(obj, SKEL)
    assert not mapping.missing_required, mapping.missing_required
    world = scene_io.read_joint_tracks(bpy.context, obj, mapping, SKEL, 1, frames)
    return scene_io.to_model_space(world, bpy.context.scene)


@pytest.mark.parametrize("variant", ["cmu", "six_channel_cm"])
def test_blender_imports_the_cli_bvh(scene, cmu_pair_dir, random_checkpoint, tmp_path, variant):
    source = read_bvh(cmu_pair_dir / "a.bvh")
    unit = 0.0564
    if variant == "six_channel_cm":
        source, unit = cmu_six_channel_cm(source), 0.01
    clip = tmp_path / "actor.bvh"
    write_bvh(clip, source)
    args = generate.parser().parse_args(["--actor", str(clip), "--out", str(tmp_path / "r.bvh"), "--checkpoint",
                                         str(random_checkpoint), "--steps", "1", "--device", "cpu"])
    results, actor, skel = generate.reaction(args)
    [path] = generate.write_result(args.out, results, actor, skel, 0)
    frames = min(40, source.num_frames)
    got = _imported_joints(path, unit, frames)
    gap = np.linalg.norm(got - results[0, :frames], axis=-1)
    print(f"\n{variant}: Blender's import of the CLI BVH vs the pipeline's joints: {gap.max() * 1000:.3f} mm at most")
    assert gap.max() < 1e-3
