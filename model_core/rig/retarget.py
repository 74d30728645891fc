"""Model joint positions -> per-bone local rotations for any rig rest pose (Blender pose math).

Blender evaluates a pose bone as M_b = M_p @ inv(Rest_p) @ Rest_b @ Basis_b (a root: Rest_b @
Basis_b), Rest = Bone.matrix_local, Basis = T(location) @ R(rotation_quaternion). We track per
bone the armature-space delta D_b = G_b @ R_b^T (posed rotation times inverse rest rotation):
it carries the bone's rest offsets to posed ones, so a child's posed head is
head_p' + D_p (head_b - head_p) and the local rotation is L_b = R_b^T D_p^T D_b R_b.

Per mapped bone, parents first:
- swing: the shortest rotation, starting from the parent's delta, that turns the rest vector
  from the bone's head to its aim point onto the model's direction joint[child] - joint[head].
  The aim point is the head of the rig bone mapped to the model child joint (a descendant
  first; if none, the next joint down the model chain that has one), else the bone's own
  tail. Model joints that sit on their parent (CMU LHipJoint, Neck, LeftShoulder, ...) are
  skipped; at branches the hips aim up the spine, the chest up the neck, the wrist at the
  index base.
- twist about that direction (two-vector alignment, the aim stays exact):
  hips: hip line; chest (joint where the shoulders branch): shoulder line (between the first
  joints off the chest that have bones: CMU upper arms, ReMoCap clavicles), also on the rig
  bone the two arm chains hang from when that lies below the chest's bone (Mixamo Spine2
  under the Neck mapped to the CMU chest: it turns about its axis to the next mapped bone
  up, which stays put; the arms follow the shoulder line); wrist: thumb;
  upper arm / thigh: the bend normal of the limb, only when the rest limb is bent and the
  target limb is bent enough to define a plane (faded in with the bend). Every other bone,
  and a straight limb, keeps the minimal swing: it takes no twist of its own. Where a twist
  is only partly faded in, it is followed continuously over time (frames are in time order).
- links: an unmapped bone carrying exactly one mapped bone, on no mapped bone's aim, whose rest
  vector to that child runs along its parent bone (a Character Creator BVH clavicle in the file's
  all-zero pose, stacked on the spine) turns that vector from its own posed head toward the
  child's joint, so the child lands on its joint; a link across its parent (a Mixamo or Rigify
  clavicle in a T- or A-pose) stays rigid with its parent and keeps the rest girdle.
- fingers: every bone of a FingerChain points along its model finger direction.
The root bone's head follows the model root joint: horizontal position exact, height along
`up` scaled by rig leg length / model leg length, so feet meet the floor (the plane through
the armature origin perpendicular to `up`). Bones are assumed to inherit rotation (Blender's
default); other bones never translate.

The per-bone plan lives in `planner`, the rig types in `rest`, the pose FK in `posed`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..skeleton import Skeleton
from .joints import joint_specs
from .mapping import MappingError, RigMapping
from .planner import BonePlan, ModelTopology, Planner, aim_target
from .rest import FingerChain, RetargetResult, RigRest
from ..rotations import (make_compatible, qaxis_angle, qbetween, qconj, qfrom_matrix, qmul, qrot, sin_between,
                        smoothstep, unit)


# ---- input checks ----------------------------------------------------------------------------
def _check(rest: RigRest, bone_joint, joints, skeleton: Skeleton, fingers, up):
    if not isinstance(rest, RigRest):
        raise ValueError(f"rest must be a RigRest; got {type(rest).__name__}")
    bj = np.asarray(bone_joint)
    if bj.shape != (rest.num_bones,):
        raise ValueError(f"bone_joint must have shape ({rest.num_bones},), one entry per rig bone; "
                         f"got {bj.shape}")
    if bj.size and not np.issubdtype(bj.dtype, np.integer):
        if not np.all(np.isfinite(bj)) or not np.all(bj == np.round(bj)):
            raise ValueError("bone_joint must hold integer joint indices (-1 for unmapped)")
    bj = bj.astype(np.int64)
    nj = skeleton.num_joints
    bad = np.flatnonzero((bj < -1) | (bj >= nj))
    if bad.size:
        raise ValueError(f"bone_joint index out of range for bone {rest.bone_names[bad[0]]!r}: "
                         f"{bj[bad[0]]} (skeleton {skeleton.name!r} has {nj} joints; -1 = unmapped)")
    if not (bj == skeleton.index(skeleton.root)).any():
        raise ValueError(f"no rig bone is mapped to the model root joint {skeleton.root!r}; "
                         "map the rig's hips/pelvis bone to it")
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (nj, 3) or arr.shape[0] < 1:
        raise ValueError(f"joints must have shape (frames >= 1, {nj}, 3) for skeleton "
                         f"{skeleton.name!r}; got {np.shape(joints)}")
    if not np.isfinite(arr).all():
        t, j = np.argwhere(~np.isfinite(arr).all(axis=-1))[0]
        raise ValueError(f"joints contain NaN or inf (first at frame {t}, joint "
                         f"{skeleton.joint_names[j]!r})")
    u = np.asarray(up, dtype=np.float64)
    if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) == 0.0:
        raise ValueError(f"up must be a finite non-zero 3-vector; got {up!r}")
    seen = {}
    for chain in fingers:
        if not isinstance(chain, FingerChain):
            raise ValueError(f"fingers must hold FingerChain objects; got {type(chain).__name__}")
        key = (chain.side, chain.finger)
        if key in seen:
            raise ValueError(f"two FingerChains for the {chain.side} {chain.finger}")
        seen[key] = chain
        for i, b in enumerate(chain.bones):
            if not 0 <= b < rest.num_bones:
                raise ValueError(f"FingerChain {chain.side} {chain.finger}: bone index {b} out of "
                                 f"range (rig has {rest.num_bones} bones)")
            if i and not _descends(rest.parents, b, chain.bones[i - 1]):
                raise ValueError(f"FingerChain {chain.side} {chain.finger}: bone "
                                 f"{rest.bone_names[b]!r} is not below "
                                 f"{rest.bone_names[chain.bones[i - 1]]!r}; list bones base to tip")
    return bj, arr, u / np.linalg.norm(u)


def _descends(parents: np.ndarray, child: int, ancestor: int) -> bool:
    p = int(parents[child])
    while p >= 0 and p != ancestor:
        p = int(parents[p])
    return p == ancestor


# ---- the solver ------------------------------------------------------------------------------
def _solve(dp: np.ndarray, plan: BonePlan, joints: np.ndarray, head: np.ndarray) -> np.ndarray:
    """Delta rotation (N, 4) of one bone posed at `head` (N, 3): swing from the parent's delta,
    then the twist."""
    if plan.primary.pairs:
        t = aim_target(joints, plan.primary, head)
        ds = qmul(qbetween(qrot(dp, plan.primary.rest), t), dp)
    else:  # no aim of its own: the parent's delta carries the primary
        t, ds = qrot(dp, np.broadcast_to(plan.primary.rest, dp[:, 1:].shape)), dp
    sec = plan.secondary
    if sec is None:
        return ds
    s = aim_target(joints, sec)
    if len(sec.pairs) == 1:
        sin = sin_between(t, s)
    else:  # bend normal: |a x b| / (|a| |b|) of the two limb segments
        a, b = (joints[:, q] - joints[:, p] for p, q in sec.pairs)
        sin = np.linalg.norm(s, axis=-1) / np.maximum(
            np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-300)
    u, nt = unit(t)
    p = qrot(ds, sec.rest)
    p = p - np.einsum("ni,ni->n", p, u)[:, None] * u
    q = s - np.einsum("ni,ni->n", s, u)[:, None] * u
    theta = np.arctan2(np.einsum("ni,ni->n", u, np.cross(p, q)), np.einsum("ni,ni->n", p, q))
    w = smoothstep(sin, *sec.ramp) * (nt > 0.0)
    return qmul(qaxis_angle(u, w * _continuous_twist(theta, w)), ds)


def _continuous_twist(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Unwrap the twist over time inside each run of frames where it is only partly applied.

    With 0 < w < 1, w * theta would jump where theta wraps at +-pi; inside such a run we
    follow theta continuously from the run's first frame (where w rises from 0 or falls
    from 1, so any branch is seamless). Elsewhere the principal value is exact.
    """
    partial = (w > 0.0) & (w < 1.0)
    if not partial.any():
        return theta
    unwrapped = np.unwrap(theta)
    start = partial & ~np.concatenate([[False], partial[:-1]])
    first = np.maximum.accumulate(np.where(start, np.arange(theta.size), 0))
    return np.where(partial, unwrapped - (unwrapped[first] - theta[first]), theta)


def retarget(rest: RigRest, bone_joint: np.ndarray, joints: np.ndarray, skeleton: Skeleton,
             fingers: Sequence[FingerChain] = (), up: Sequence[float] = (0, 0, 1), *,
             coincident_tol: float | None = None) -> RetargetResult:
    """Per-bone local quaternions and root location that make `rest` follow `joints` (N, J, 3).

    bone_joint: (B,) model joint whose position the bone's head follows, -1 if unmapped.
    joints: armature-space positions in the rig's units, in `skeleton` joint order, frames
    in time order. fingers: chains skipped when the skeleton has no joints for them.
    up: the up axis in armature space. coincident_tol: distance (rig units) under which a
    model joint counts as sitting on its parent (default: 2% of the model leg length).
    """
    bone_joint, joints, up = _check(rest, bone_joint, joints, skeleton, fingers, up)
    n, nb = joints.shape[0], rest.num_bones
    model = ModelTopology(skeleton, joints, coincident_tol)
    planner = Planner(rest, bone_joint, model, fingers)
    plans = planner.plans()
    root_joint = skeleton.index(skeleton.root)
    root = planner.bone_for(root_joint, None)

    scale = _height_scale(model, planner)
    target_root = joints[:, root_joint]
    height = target_root @ up
    target_root = target_root + ((scale - 1.0) * height)[:, None] * up

    qrest = qfrom_matrix(rest.rest_rotations)
    ident = np.zeros((n, 4))
    ident[:, 0] = 1.0
    delta = np.empty((nb, n, 4))
    head = np.empty((nb, n, 3))
    rotations = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, nb, 1))
    location = np.zeros((n, 3))
    for b in range(nb):
        p = int(rest.parents[b])
        dp = delta[p] if p >= 0 else ident
        offset = rest.heads[b] - (rest.heads[p] if p >= 0 else 0.0)
        base = head[p] if p >= 0 else np.zeros((n, 3))
        if b == root:  # Rest_b T(loc): the head moves by D_p R_b loc
            local = qrot(qconj(dp), target_root - base) - offset
            location = local @ rest.rest_rotations[b]
            head[b] = target_root
        else:
            head[b] = base + qrot(dp, offset)
        if plans[b] is None:
            delta[b] = dp
            continue
        delta[b] = _solve(dp, plans[b], joints, head[b])
        qr = qrest[b]
        loc = qmul(qmul(qconj(qr), qmul(qconj(dp), delta[b])), qr)
        rotations[:, b] = loc / np.linalg.norm(loc, axis=-1, keepdims=True)
    rotations[0] *= np.where(rotations[0, :, :1] < 0.0, -1.0, 1.0)
    rotations = make_compatible(rotations)
    return RetargetResult(rotations=rotations, root_location=location, root_index=int(root),
                          height_scale=float(scale))


def _height_scale(model: ModelTopology, planner: Planner) -> float:
    """Rig leg length / model leg length over the legs both sides have (1 without legs)."""
    rig, ref = [], []
    for path, length in zip(model.legs, model.leg_length):
        if path is None or not length:
            continue
        bones = [planner.bone_for(j, None) for j in path]
        if min(bones) < 0:
            continue
        heads = planner.rest.heads[bones]
        rig.append(np.linalg.norm(np.diff(heads, axis=0), axis=1).sum())
        ref.append(length)
    return float(np.sum(rig) / np.sum(ref)) if rig else 1.0


# ---- which model joint each rig bone follows ------------------------------------------------
COINCIDENT_RIG_FRACTION = 0.01  # of the rig's height: a bone head this near its parent joint's


def bone_joint_array(rest: RigRest, mapping: RigMapping, skeleton: Skeleton) -> np.ndarray:
    """(B,) model joint index at each bone's head, -1 where the bone is unmapped.

    A bone mapped to a joint the model always has on its parent (CMU LeftShoulder on Spine1)
    is left unmapped, i.e. rigid with its parent, unless the rig also has its head there
    (a BVH file or import): a Mixamo or Rigify clavicle cannot aim along a zero-length model bone.
    """
    out = np.full(rest.num_bones, -1, dtype=np.int64)
    index = {n: i for i, n in enumerate(rest.bone_names)}
    specs = joint_specs(skeleton)
    head_of = {j: b for b, j in mapping.bone_joints().items()}
    tol = COINCIDENT_RIG_FRACTION * float(np.ptp(rest.heads, axis=0).max())
    for bone, joint in mapping.bone_joints().items():
        if bone not in index:
            raise MappingError(f"mapped bone {bone!r} (joint {joint!r}) is not in the rig")
        parent = skeleton.parents[skeleton.index(joint)]
        if specs[joint].coincident and parent >= 0:
            pbone = head_of.get(skeleton.joint_names[parent])
            if pbone is None or np.linalg.norm(rest.heads[index[bone]]
                                               - rest.heads[index[pbone]]) > tol:
                continue
        out[index[bone]] = skeleton.index(joint)
    return out
