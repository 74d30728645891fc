"""Retarget benchmark: `python -m model_core.rig.retarget_bench` times 1000 frames on a ~60-bone rig."""
from __future__ import annotations

import time

import numpy as np

from ..skeleton import FINGERS
from .rest import FingerChain, RigRest
from .retarget import retarget
from ..rotations import qaxis_angle, qmul, qrot


def bench_case(frames: int, seed: int = 0):
    """A 60-bone CMU-topology rig (a bone per joint, 3-bone finger chains) and random poses."""
    from ..skeleton import preset

    skel = preset("cmu")
    rng = np.random.default_rng(seed)
    j = skel.num_joints
    offsets = rng.normal(size=(j, 3)) * 0.03
    offsets[:, 2] += 0.1
    for name in ("LHipJoint", "RHipJoint", "LowerBack", "Neck", "LeftShoulder", "RightShoulder"):
        offsets[skel.index(name)] = 0.0
    rest_pos = np.zeros((j, 3))
    for c in range(1, j):
        rest_pos[c] = rest_pos[skel.parents[c]] + offsets[c]
    names, parents, heads, tails, bj = [], [], [], [], []
    ends = {"LeftHandIndex1End", "RightHandIndex1End", "LThumbEnd", "RThumbEnd"}
    index_of = {}
    for c, name in enumerate(skel.joint_names):
        if name in ends:
            continue
        kids = [k for k in range(j) if skel.parents[k] == c and np.linalg.norm(offsets[k]) > 0]
        tail = rest_pos[kids[0]] if kids else rest_pos[c] + (0, 0, 0.05)
        index_of[name] = len(names)
        p = skel.parents[c]
        names.append(name)
        parents.append(index_of[skel.joint_names[p]] if p >= 0 else -1)
        heads.append(rest_pos[c])
        tails.append(tail)
        bj.append(c)
    for name, parent in (("LeftForeArmTwist", "LeftForeArm"), ("RightForeArmTwist", "RightForeArm"),
                         ("HeadTop", "Head")):  # unmapped extras, as real rigs have
        names.append(name)
        parents.append(index_of[parent])
        heads.append(tails[index_of[parent]])
        tails.append(tails[index_of[parent]] + (0, 0, 0.05))
        bj.append(-1)
    chains = []
    for side, hand in (("left", "LeftHand"), ("right", "RightHand")):
        for f, finger in enumerate(FINGERS):
            bones, parent = [], index_of[hand]
            start = rest_pos[skel.index(hand)] + (0.02 * f, 0.0, 0.08)
            for k in range(3):
                names.append(f"{side}_{finger}_{k}")
                parents.append(parent)
                heads.append(start + (0, 0, 0.03 * k))
                tails.append(start + (0, 0, 0.03 * (k + 1)))
                bj.append(-1)
                parent = len(names) - 1
                bones.append(parent)
            chains.append(FingerChain(side, finger, tuple(bones)))
    heads, tails = np.array(heads), np.array(tails)
    rots = np.empty((len(names), 3, 3))
    for i in range(len(names)):
        y = (tails[i] - heads[i]) / np.linalg.norm(tails[i] - heads[i])
        x = np.cross(y, (1.0, 0, 0) if abs(y[0]) < 0.9 else (0, 1.0, 0))
        x /= np.linalg.norm(x)
        rots[i] = np.stack([x, y, np.cross(x, y)], axis=1)
    rest = RigRest(tuple(names), np.array(parents), heads, tails, rots)
    # random poses: local rotations of up to ~0.6 rad per joint, forward kinematics
    axis = rng.normal(size=(frames, j, 3)) * 0.35
    g = np.empty((frames, j, 4))
    pos = np.empty((frames, j, 3))
    ang = np.linalg.norm(axis, axis=-1)
    local = qaxis_angle(axis / np.maximum(ang, 1e-12)[..., None], ang)
    g[:, 0], pos[:, 0] = local[:, 0], rng.normal(size=(frames, 3))
    for c in range(1, j):
        p = skel.parents[c]
        g[:, c] = qmul(g[:, p], local[:, c])
        pos[:, c] = pos[:, p] + qrot(g[:, p], offsets[c])
    return rest, np.array(bj), pos, skel, chains


def bench_retarget(frames: int = 1000, repeats: int = 3) -> float:
    """Print and return the best seconds to retarget `frames` frames onto a ~60-bone rig."""
    rest, bj, joints, skel, chains = bench_case(frames)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        retarget(rest, bj, joints, skel, chains)
        best = min(best, time.perf_counter() - t0)
    print(f"retarget: {frames} frames x {rest.num_bones} bones: {best:.3f} s")
    return float(best)


if __name__ == "__main__":
    bench_retarget()
