"""Single-person trials (a motion prior's data) as world joint positions on a model skeleton.

A folder may hold BVH files and ASF/AMC files (each `.amc` beside one `.asf`). A trial is
named `<subject>_<trial>` with both numbers as integers (`002_01.bvh` and `02_01.amc` are the
same trial, `2_1`); where both formats hold a trial, the AMC (CMU's original) is used.

BVH files with Character Creator names (`CC_Base_*`, Y up, centimetres, frame 0 a T-pose)
are retargeted onto the `cmu` skeleton's proportions: each model bone keeps its rest offset
(`CMU_REST_OFFSETS_M`) in the frame of the CC joint that drives it, aligned on the T-pose,
and the root path is scaled by the leg-length ratio so the stride still fits the legs. Other
BVH files are read by joint name (`joint_positions_for`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..skeleton import CMU_REST_OFFSETS_M, Skeleton, rest_positions
from .asfamc import AsfAmcError, joint_positions_from_amc, read_amc, read_asf
from .bvh import BvhMotion, forward_kinematics, joint_positions_for, read_bvh

CC_UNIT_M = 0.01
CC_ROOT = "CC_Base_Hip"
# cmu joint -> the CC joints (from, to) whose direction its bone from the parent takes;
# the hip and clavicle offsets instead ride rigidly on the pelvis and chest frames
_CC_BONES = {"Spine": ("CC_Base_Hip", "CC_Base_Spine02"),
             "Spine1": ("CC_Base_Spine02", "CC_Base_NeckTwist01"),
             "Neck1": ("CC_Base_NeckTwist01", "CC_Base_Head"),
             "Head": ("CC_Base_NeckTwist01", "CC_Base_Head")}
for _side, _s in (("Left", "L"), ("Right", "R")):
    _CC_BONES.update({
        f"{_side}Leg": (f"CC_Base_{_s}_Thigh", f"CC_Base_{_s}_Calf"),
        f"{_side}Foot": (f"CC_Base_{_s}_Calf", f"CC_Base_{_s}_Foot"),
        f"{_side}ToeBase": (f"CC_Base_{_s}_Foot", f"CC_Base_{_s}_ToeBase"),
        f"{_side}ForeArm": (f"CC_Base_{_s}_Upperarm", f"CC_Base_{_s}_Forearm"),
        f"{_side}Hand": (f"CC_Base_{_s}_Forearm", f"CC_Base_{_s}_Hand"),
        f"{_side}HandIndex1": (f"CC_Base_{_s}_Hand", f"CC_Base_{_s}_Index1"),
        f"{_side}HandIndex1End": (f"CC_Base_{_s}_Index1", f"CC_Base_{_s}_Index2"),
        f"{_s}ThumbEnd": (f"CC_Base_{_s}_Hand", f"CC_Base_{_s}_Thumb2"),
    })
_PELVIS = {"LeftUpLeg", "RightUpLeg"}
_CHEST = {"LeftArm", "RightArm"}
_FRAMES = {"pelvis": ("CC_Base_L_Thigh", "CC_Base_R_Thigh", "CC_Base_Hip", "CC_Base_Spine02"),
           "chest": ("CC_Base_L_Upperarm", "CC_Base_R_Upperarm", "CC_Base_Spine02", "CC_Base_NeckTwist01")}


class SingleDataError(ValueError):
    """Single-person data is missing or malformed; the message says what to fix."""


@dataclass(frozen=True)
class SoloTake:
    """One single-person trial: world positions (F, J, 3), metres, Y up, at `fps`."""

    name: str
    positions: np.ndarray
    fps: float


def trial_key(stem: str) -> str:
    """'002_01' and '02_01' -> '2_1' (subject and trial as integers); other names unchanged."""
    m = re.fullmatch(r"0*(\d+)_0*(\d+)", stem)
    return f"{int(m.group(1))}_{int(m.group(2))}" if m else stem


def is_cc_bvh(motion: BvhMotion) -> bool:
    """True for a Character Creator BVH (CC_Base_* joint names)."""
    return CC_ROOT in motion.skeleton.names


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _body_frame(pos: np.ndarray, names, left: str, right: str, low: str, high: str) -> np.ndarray:
    """(F, 3, 3) columns (left, up, forward) of a body part from CC joint positions."""
    x = _unit(pos[:, names.index(left)] - pos[:, names.index(right)])
    up = pos[:, names.index(high)] - pos[:, names.index(low)]
    y = _unit(up - (up * x).sum(-1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def cc_to_cmu(motion: BvhMotion, skeleton: Skeleton) -> np.ndarray:
    """Retarget a CC BVH onto the `cmu` skeleton's proportions: (F, J, 3) metres.

    Every bone keeps its `CMU_REST_OFFSETS_M` length; limbs and spine take the direction of
    the matching CC segment, the hip and clavicle offsets ride on the CC pelvis and chest
    frames (the rest offsets face +Z, left +X), zero offsets stay zero. The root path is
    scaled by the leg-length ratio, so the stride still fits the legs.
    """
    names = motion.skeleton.names
    needed = {n for pair in _CC_BONES.values() for n in pair} | {n for f in _FRAMES.values() for n in f}
    missing = sorted(n for n in needed if n not in names)
    if missing:
        raise SingleDataError(f"Character Creator BVH lacks joints {missing} needed to retarget "
                              f"onto skeleton {skeleton.name!r}")
    pos = forward_kinematics(motion, CC_UNIT_M)
    frames = {k: _body_frame(pos, names, *v) for k, v in _FRAMES.items()}
    rest = rest_positions(skeleton, CMU_REST_OFFSETS_M)
    seg = lambda a, b: np.linalg.norm(pos[:, names.index(b)] - pos[:, names.index(a)], axis=-1).mean()
    cc_leg = seg("CC_Base_L_Thigh", "CC_Base_L_Calf") + seg("CC_Base_L_Calf", "CC_Base_L_Foot")
    cmu_leg = sum(np.linalg.norm(rest[skeleton.index(a)] - rest[skeleton.index(b)])
                  for a, b in (("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot")))
    out = np.zeros((motion.num_frames, skeleton.num_joints, 3))
    out[:, skeleton.index(skeleton.root)] = pos[:, names.index(CC_ROOT)] * (cmu_leg / cc_leg)
    for j, name in enumerate(skeleton.joint_names):
        p = skeleton.parents[j]
        if p < 0:
            continue
        offset = rest[j] - rest[p]
        if name in _CC_BONES:
            a, b = _CC_BONES[name]
            step = _unit(pos[:, names.index(b)] - pos[:, names.index(a)]) * np.linalg.norm(offset)
        elif name in _PELVIS or name in _CHEST:
            step = frames["pelvis" if name in _PELVIS else "chest"] @ offset
        else:
            step = np.zeros(3)
            if np.linalg.norm(offset) > 1e-9:
                raise SingleDataError(f"no CC retarget rule for joint {name!r}")
        out[:, j] = out[:, p] + step
    return out


# height of the lowest foot joint of a planted foot above the floor (the CMU pair: 2-5 cm)
PLANTED_JOINT_HEIGHT_M = 0.03


# the training data's own spread of that height (the CMU pair's planted joints: 2-5 cm)
FLOOR_TOLERANCE_M = 0.03


def floor_offset(positions: np.ndarray, skeleton: Skeleton) -> float:
    """How far (m, along Y) a clip's floor is above the training data's: the 5th percentile of its lowest
    foot joint's height per frame, less `PLANTED_JOINT_HEIGHT_M`."""
    feet = np.asarray(positions, np.float64)[:, skeleton.indices(skeleton.feet), 1].min(axis=1)
    return float(np.percentile(feet, 5) - PLANTED_JOINT_HEIGHT_M)


def off_floor(positions: np.ndarray, skeleton: Skeleton) -> float:
    """`floor_offset`, or 0 where the clip's floor is within the training data's own spread of it
    (`FLOOR_TOLERANCE_M`): such a clip already stands where the network learned to stand."""
    offset = floor_offset(positions, skeleton)
    return offset if abs(offset) > FLOOR_TOLERANCE_M else 0.0


def _ground(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Shift a clip vertically so a planted foot's lowest joint is `PLANTED_JOINT_HEIGHT_M` up."""
    return positions - np.array([0.0, floor_offset(positions, skeleton), 0.0])


def load_solo_takes(root: str | Path, skeleton: Skeleton) -> list[SoloTake]:
    """All single-person trials under root (BVH and ASF/AMC, any depth), grounded on the floor.

    Read once per folder and skeleton in a process (the arrays are read-only).
    """
    base = Path(root).expanduser().resolve()
    return list(_load_cached(str(base), skeleton.name, tuple(skeleton.joint_names)))


@lru_cache(maxsize=4)
def _load_cached(root: str, skeleton_name: str, joint_names: tuple[str, ...]) -> tuple[SoloTake, ...]:
    from ..skeleton import preset

    skeleton = preset(skeleton_name)
    if skeleton.joint_names != joint_names:
        raise SingleDataError(f"skeleton {skeleton_name!r} is not the preset of that name")
    base = Path(root)
    if not base.exists():
        raise SingleDataError(f"single-person data folder {root!r} does not exist (resolved to "
                              f"{base.resolve()}); point data.solo_root at it")
    takes: dict[str, SoloTake] = {}
    for path in sorted(base.rglob("*.bvh")):
        motion = read_bvh(path)
        if is_cc_bvh(motion):
            positions = cc_to_cmu(motion, skeleton)[1:]  # frame 0: the converter's pose
        else:
            positions = joint_positions_for(skeleton, motion, 1.0)
        fps = float(round(motion.fps)) if abs(motion.fps - round(motion.fps)) < 1e-4 * motion.fps else motion.fps
        takes[trial_key(path.stem)] = SoloTake(path.stem, positions, fps)
    for path in sorted(base.rglob("*.amc")):
        asfs = sorted(path.parent.glob("*.asf"))
        if len(asfs) != 1:
            raise SingleDataError(f"{path}: an AMC file needs exactly one .asf beside it, found "
                                  f"{[a.name for a in asfs]}")
        try:
            asf = read_asf(asfs[0])
            positions = joint_positions_from_amc(skeleton, asf, read_amc(path, asf))
        except AsfAmcError as exc:
            raise SingleDataError(str(exc)) from None
        takes[trial_key(path.stem)] = SoloTake(path.stem, positions, 120.0)
    if not takes:
        raise SingleDataError(f"no single-person trials (.bvh or .asf/.amc) under {base}")
    out = []
    for _, t in sorted(takes.items()):
        positions = _ground(t.positions, skeleton)
        positions.setflags(write=False)
        out.append(SoloTake(t.name, positions, t.fps))
    return tuple(out)
