"""How often the structural matcher agrees with the names on real BVH files: every shared
CMU/iClone BVH, bones renamed b00.., at chosen frames; prints the counts and each difference.

    PYTHONPATH=. python tools/check_mapping_bvh.py [--frames rest|mid]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from model_core.motion.bvh import read_bvh
from model_core.rig.mapping import RigHierarchy, resolve_mapping, rig_from_bvh
from model_core.skeleton import preset

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def main() -> None:
    """Print agreement counts of the name presets and the structural matcher."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", choices=("rest", "mid"), default="rest",
                    help="rest: frames 0 and 1 (the files' T-pose); mid: 1/3, 1/2, 2/3 of each clip")
    args = ap.parse_args()
    files = sorted((DATA / "cmu_single" / "bvh").glob("*.bvh")) + sorted((DATA / "cmu_pairs").glob("*/*.bvh"))
    if not files:
        raise SystemExit(f"no BVH files under {DATA}")
    cmu, agree, differ = preset("cmu"), 0, 0
    for path in files:
        motion = read_bvh(path)
        n = motion.num_frames
        for frame in ((0, 1) if args.frames == "rest" else (n // 3, n // 2, 2 * n // 3)):
            rig = rig_from_bvh(motion, frame)
            renamed = {name: f"b{k:02d}" for k, name in enumerate(rig.names)}
            anon = RigHierarchy(tuple(renamed.values()), rig.parents, rig.heads)
            by_name, by_shape = resolve_mapping(rig, cmu), resolve_mapping(anon, cmu)
            diff = [j for j, b in by_name.joint_to_bone.items() if by_shape.joint_to_bone.get(j) != renamed[b]]
            if diff or by_name.missing_required or by_shape.missing_required:
                differ += 1
                print(f"{path.name} frame {frame}: differs on {diff or by_shape.missing_required}")
            else:
                agree += 1
    print(f"{len(files)} files, {args.frames} frames: structure agrees with the names on {agree} "
          f"hierarchies, differs on {differ}")


if __name__ == "__main__":
    main()
