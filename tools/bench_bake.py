"""Bake benchmark: seconds to bake 1000 frames of model joints onto a ~60-bone rig (real bpy).

Usage: .venv/bin/python tools/bench_bake.py [--frames 1000] [--repeats 3]
The joints come from reading a keyed CMU-named actor; the reactor is the Mixamo test rig
(65 bones with full fingers, FBX-style object scale 0.01). Prints the best of `repeats`.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(REPO / "tests" / "blender")]

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import rigs  # noqa: E402
from model_core.rig.retarget import retarget  # noqa: E402
from model_core.skeleton import preset  # noqa: E402
from remos_blender import bake, scene_io  # noqa: E402
from remos_blender.rig_mapping import finger_chains, resolve_mapping  # noqa: E402


def main(argv=None) -> None:
    """Run the benchmark and print a small table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    skel = preset("cmu")
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, range(1, args.frames + 1))
    t0 = time.perf_counter()
    joints = scene_io.read_joint_tracks(bpy.context, actor, resolve_mapping(actor, skel), skel,
                                        1, args.frames)
    t_read = time.perf_counter() - t0
    reactor = rigs.build_mixamo_rig("Reactor", location=(1.0, 0.0, 0.0))
    mapping = resolve_mapping(reactor, skel)
    rest = bake.rig_rest(reactor)
    best_bake = best_retarget = np.inf
    for i in range(args.repeats):
        t0 = time.perf_counter()
        action = bake.bake_reaction(reactor, joints, mapping, skel, 1, f"bench{i}")
        best_bake = min(best_bake, time.perf_counter() - t0)
        bpy.data.actions.remove(action)
        t0 = time.perf_counter()
        retarget(rest, bake.bone_joint_array(rest, mapping, skel), joints, skel,
                 fingers=finger_chains(reactor, mapping))
        best_retarget = min(best_retarget, time.perf_counter() - t0)
    print(f"machine: {platform.processor() or platform.machine()}, bpy {bpy.app.version_string}")
    print(f"read actor    {args.frames} frames x {len(actor.data.bones)} bones: {t_read:.3f} s")
    print(f"bake reaction {args.frames} frames x {rest.num_bones} bones: {best_bake:.3f} s "
          f"(retarget alone {best_retarget:.3f} s; target < 2 s)")


if __name__ == "__main__":
    main()
