"""BVH files another studio would send, built in the test from the shared CMU take with the
project's BVH writer (never committed): other joint names, fewer joints, every joint with 6
channels, centimetres."""
from __future__ import annotations

import dataclasses

import numpy as np

from model_core.motion.bvh import CMU_UNIT_M, BvhMotion, BvhSkeleton, forward_kinematics, motion_from_positions
from model_core.rig.bvh_rig import rest_heads



def _side(s: str, side: str) -> dict[str, tuple[str, str]]:
    return {f"UpperArm_{s}": (f"{side}Arm", "Chest"), f"LowerArm_{s}": (f"{side}ForeArm", f"UpperArm_{s}"),
            f"Hand_{s}": (f"{side}Hand", f"LowerArm_{s}"), f"UpperLeg_{s}": (f"{side}UpLeg", "Hips"),
            f"LowerLeg_{s}": (f"{side}Leg", f"UpperLeg_{s}"), f"Foot_{s}": (f"{side}Foot", f"LowerLeg_{s}"),
            f"Toes_{s}": (f"{side}ToeBase", f"Foot_{s}")}


# the studio naming: new name -> (the CMU joint it stands on, new parent), parents first
STUDIO = {"Hips": ("Hips", None), "Spine": ("Spine", "Hips"), "Chest": ("Spine1", "Spine"),
          "Neck": ("Neck1", "Chest"), "Head": ("Head", "Neck"), **_side("L", "Left"), **_side("R", "Right")}
# end sites: the CMU end site (or joint) each leaf's End Site stands on
STUDIO_ENDS = {"Head": "HeadEnd", "Hand_L": "LeftHandIndex1End", "Hand_R": "RightHandIndex1End",
               "Toes_L": "LeftToeBaseEnd", "Toes_R": "RightToeBaseEnd"}


def studio_bvh(cmu: BvhMotion, frames: slice = slice(1, 121), unit_m: float = 0.01,
               order: str = "XYZ") -> BvhMotion:
    """The CMU take on the issue's 19-joint studio skeleton, 6 channels on every joint, `unit_m`
    metres per unit (centimetres by default): the CMU rest pose as its rest pose, the CMU joints'
    own positions as its motion."""
    world = forward_kinematics(cmu, CMU_UNIT_M)[frames] / unit_m
    cmu_index = {n: i for i, n in enumerate(cmu.skeleton.names)}
    names, parents, sources, ends = [], [], [], []
    for name, (source, parent) in STUDIO.items():
        names.append(name)
        parents.append(names.index(parent) if parent else -1)
        sources.append(cmu_index[source])
        ends.append(False)
        if name in STUDIO_ENDS:
            names.append(f"{name}End")
            parents.append(len(names) - 2)
            sources.append(cmu_index[STUDIO_ENDS[name]])
            ends.append(True)
    positions = world[:, sources]
    rest = rest_heads(cmu.skeleton)[sources] * (CMU_UNIT_M / unit_m)   # the CMU rest (T) pose is the studio's
    offsets = np.array([rest[j] - rest[p] if p >= 0 else np.zeros(3) for j, p in enumerate(parents)])
    six = ("Xposition", "Yposition", "Zposition") + tuple(f"{a}rotation" for a in order)
    skeleton = BvhSkeleton(tuple(names), tuple(parents), offsets, tuple(() if e else six for e in ends), tuple(ends))
    return motion_from_positions(skeleton, positions, 1.0, cmu.frame_time)


def numbered_bvh(cmu: BvhMotion, frames: slice = slice(1, 121)) -> BvhMotion:
    """The CMU take with its 31 joints renamed b00..b30 (layout and units kept)."""
    sk = cmu.skeleton
    count, names = 0, []
    for name, end in zip(sk.names, sk.end_sites):
        names.append(f"{names[-1]}End" if end else f"b{count:02d}")
        count += not end
    return BvhMotion(dataclasses.replace(sk, names=tuple(names)), cmu.frame_time, cmu.motion[frames])


def cmu_six_channel_cm(cmu: BvhMotion, frames: slice = slice(1, 121)) -> BvhMotion:
    """The CMU take in centimetres with 6 channels on every joint (CMU joint names kept)."""
    sk = cmu.skeleton
    world = forward_kinematics(cmu, CMU_UNIT_M)[frames] / 0.01
    six = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    skeleton = dataclasses.replace(sk, offsets=sk.offsets * (CMU_UNIT_M / 0.01),
                                   channels=tuple(() if e else six for e in sk.end_sites))
    return motion_from_positions(skeleton, world, 1.0, cmu.frame_time)


def chain_bvh(depth: int, root: str = "j0", frames: int = 1) -> str:
    """A BVH of one joint chain `depth` joints deep, every channel 0 on each of `frames` frames."""
    lines = ["HIERARCHY", f"ROOT {root}", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition "
             "Zrotation Yrotation Xrotation"]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    values = " ".join(["0"] * (6 + 3 * (depth - 1)))
    return "\n".join(lines + ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"] + [values] * frames) + "\n"

