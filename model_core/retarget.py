"""Model joint positions -> per-bone local rotations for any rig rest pose (Blender pose math).

Blender evaluates a pose bone as M_b = M_p @ inv(Rest_p) @ Rest_b @ Basis_b (a root: Rest_b @
Basis_b), Rest = Bone.matrix_local, Basis = T(location) @ R(rotation_quaternion). We track per
bone the armature-space delta D_b = G_b @ R_b^T (posed rotation times inverse rest rotation):
it carries the bone's rest offsets to posed ones, so a child's posed head is
head_p' + D_p (head_b - head_p) and the local rotation is L_b = R_b^T D_p^T D_b R_b.

Per mapped bone, parents first (DESIGN.md section 5):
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
- fingers: every bone of a FingerChain points along its model finger direction.
The root bone's head follows the model root joint: horizontal position exact, height along
`up` scaled by rig leg length / model leg length, so feet meet the floor (the plane through
the armature origin perpendicular to `up`). Bones are assumed to inherit rotation (Blender's
default); other bones never translate.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .skeleton import Skeleton

SIDES = ("left", "right")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")

COINCIDENT_FRACTION = 0.02  # of the model leg length: a joint nearer its parent is "on" it
LIMB_BEND_RAMP = (np.sin(np.radians(10.0)), np.sin(np.radians(25.0)))  # sin(bend): plane twist fades in
REST_BEND_MIN = np.sin(np.radians(2.0))  # a rest limb bent less than this counts as straight
SECONDARY_RAMP = (0.05, 0.2)  # sin(angle primary, secondary): two-vector twist fades in


@dataclass(frozen=True)
class RigRest:
    """A rig's rest pose in armature space (Blender Bone.matrix_local, head_local, tail_local)."""

    bone_names: tuple[str, ...]
    parents: np.ndarray         # (B,) int, -1 for a root; every parent index < child index
    heads: np.ndarray           # (B, 3)
    tails: np.ndarray           # (B, 3)
    rest_rotations: np.ndarray  # (B, 3, 3); a bone points along its local +Y

    def __post_init__(self) -> None:
        names = tuple(self.bone_names)
        b = len(names)
        parents = np.asarray(self.parents)
        heads = np.asarray(self.heads, dtype=np.float64)
        tails = np.asarray(self.tails, dtype=np.float64)
        rots = np.asarray(self.rest_rotations, dtype=np.float64)
        if b == 0:
            raise ValueError("RigRest has no bones")
        for what, arr, shape in (("parents", parents, (b,)), ("heads", heads, (b, 3)),
                                 ("tails", tails, (b, 3)), ("rest_rotations", rots, (b, 3, 3))):
            if arr.shape != shape:
                raise ValueError(f"RigRest.{what} must have shape {shape} for {b} bone names; "
                                 f"got {arr.shape}")
        if not np.issubdtype(parents.dtype, np.integer):
            raise ValueError(f"RigRest.parents must be integers; got dtype {parents.dtype}")
        parents = parents.astype(np.int64)
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(f"RigRest: bone {names[i]!r} (index {i}) has parent {p}; parents "
                                 "must come before their children (-1 for a root)")
        for what, arr in (("heads", heads), ("tails", tails), ("rest_rotations", rots)):
            if not np.isfinite(arr).all():
                raise ValueError(f"RigRest.{what} contains NaN or inf")
        ortho = np.abs(np.einsum("bji,bjk->bik", rots, rots) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero((ortho > 1e-4) | (np.linalg.det(rots) < 0.0))
        if bad.size:
            raise ValueError(f"RigRest.rest_rotations of bone {names[bad[0]]!r} is not a rotation "
                             "(pass Bone.matrix_local's 3x3 part, columns = bone axes)")
        vec = tails - heads
        length = np.linalg.norm(vec, axis=1)
        if (length <= 0.0).any():
            raise ValueError(f"RigRest: bone {names[int(np.argmin(length))]!r} has zero length")
        cos = np.einsum("bi,bi->b", vec / length[:, None], rots[:, :, 1])
        bad = np.flatnonzero(cos < 1.0 - 1e-5)
        if bad.size:
            raise ValueError(f"RigRest: bone {names[bad[0]]!r} does not point along the local +Y "
                             "of its rest rotation (is the matrix transposed?)")
        for key, val in (("bone_names", names), ("parents", parents), ("heads", heads),
                         ("tails", tails), ("rest_rotations", rots)):
            object.__setattr__(self, key, val)

    @property
    def num_bones(self) -> int:
        """B."""
        return len(self.bone_names)


@dataclass(frozen=True)
class FingerChain:
    """The rig bones of one finger, base to tip."""

    side: str     # "left" | "right"
    finger: str   # "thumb" | "index" | "middle" | "ring" | "pinky"
    bones: tuple[int, ...]

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"FingerChain.side must be one of {SIDES}; got {self.side!r}")
        if self.finger not in FINGERS:
            raise ValueError(f"FingerChain.finger must be one of {FINGERS}; got {self.finger!r}")
        object.__setattr__(self, "bones", tuple(int(b) for b in self.bones))
        if not self.bones:
            raise ValueError(f"FingerChain {self.side} {self.finger} has no bones")


@dataclass
class RetargetResult:
    """Per-frame Blender pose channels for every bone of the rig."""

    rotations: np.ndarray      # (N, B, 4) w,x,y,z local quaternions, sign-continuous per bone
    root_location: np.ndarray  # (N, 3) PoseBone.location of the root bone
    root_index: int
    height_scale: float = 1.0  # rig leg length / model leg length applied to the root height


# ---- quaternion helpers (w, x, y, z), vectorized over leading axes --------------------------
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _qmatrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def _qfrom_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (Shepperd's branch on the largest term)."""
    m = np.asarray(m, dtype=np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr,
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr], -1),
    ], axis=-2)
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    q = np.take_along_axis(cands, np.argmax(diag, -1)[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0.0, -1.0, 1.0)


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-300), n[..., 0]


def _qbetween(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking direction a onto direction b (identity where b is zero)."""
    a, _ = _unit(a)
    b, nb = _unit(b)
    c = np.einsum("...i,...i->...", a, b)
    q = np.concatenate([(1.0 + c)[..., None], np.cross(a, b)], axis=-1)
    opposite = 1.0 + c < 1e-10
    if opposite.any():  # 180 degrees: any axis perpendicular to a
        ref = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        axis, _ = _unit(np.cross(a, ref))
        q[opposite] = np.concatenate([np.zeros_like(c)[..., None], axis], -1)[opposite]
    q, _ = _unit(q)
    q[nb < 1e-300] = (1.0, 0.0, 0.0, 0.0)
    return q


def _qaxis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    return np.concatenate([np.cos(angle / 2)[..., None], axis * np.sin(angle / 2)[..., None]], -1)


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _sin_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.linalg.norm(np.cross(a, b), axis=-1) / np.maximum(den, 1e-300)


def make_compatible(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (N, ..., 4) along axis 0 so consecutive frames have dot >= 0."""
    dots = np.einsum("t...i,t...i->t...", q[1:], q[:-1])
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0), axis=0)
    out = q.copy()
    out[1:] *= flips[..., None]
    return out


# ---- quaternions -> Blender's other rotation modes ---------------------------------------------
# Blender's rotation orders: (i, j, k) axes and parity (odd orders negate), as in BLI_math_rotation.
EULER_ORDERS = {"XYZ": ((0, 1, 2), False), "XZY": ((0, 2, 1), True), "YXZ": ((1, 0, 2), True),
                "YZX": ((1, 2, 0), False), "ZXY": ((2, 0, 1), False), "ZYX": ((2, 1, 0), True)}
_GIMBAL_EPS = 16.0 * float(np.finfo(np.float32).eps)  # Blender's threshold on cos(middle angle)


def _unit_quaternions(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"quaternions must have shape (frames, ..., 4) as w, x, y, z; got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.isfinite(q).all() or (n < 1e-12).any():
        raise ValueError("quaternions contain NaN, inf or zero-length values")
    return q / n


def _euler_pair(q: np.ndarray, order: str) -> tuple[np.ndarray, np.ndarray]:
    """Blender's two Euler triples (..., 3) for unit quaternions, in `order`."""
    (i, j, k), parity = EULER_ORDERS[order]
    r = _qmatrix(q)

    def m(a: int, b: int) -> np.ndarray:  # Blender's column-major mat[a][b] = row b, column a
        return r[..., b, a]

    cy = np.hypot(m(i, i), m(i, j))
    e1, e2 = np.empty(q.shape[:-1] + (3,)), np.empty(q.shape[:-1] + (3,))
    e1[..., i] = np.arctan2(m(j, k), m(k, k))
    e1[..., j] = np.arctan2(-m(i, k), cy)
    e1[..., k] = np.arctan2(m(i, j), m(i, i))
    e2[..., i] = np.arctan2(-m(j, k), -m(k, k))
    e2[..., j] = np.arctan2(-m(i, k), -cy)
    e2[..., k] = np.arctan2(-m(i, j), -m(i, i))
    gimbal = cy <= _GIMBAL_EPS
    if gimbal.any():  # the first and last axes coincide: all of that turn goes on the first
        e1[gimbal, i] = np.arctan2(-m(k, j), m(j, j))[gimbal]
        e1[gimbal, k] = 0.0
        e2[gimbal] = e1[gimbal]
    return (-e1, -e2) if parity else (e1, e2)


def quaternion_to_euler(q: np.ndarray, order: str, compatible: bool = True) -> np.ndarray:
    """Quaternions (N, ..., 4) w,x,y,z -> Euler angles (N, ..., 3) in radians, Blender's `order`.

    Each frame is what mathutils `Quaternion.to_euler(order)` gives; with `compatible`
    (the default) frames after the first are `to_euler(order, previous)` as Blender's
    make_compatible does: of the two equivalent triples, each channel shifted by whole turns
    to within pi of the previous frame, the one nearest the previous frame (axis 0 is time).
    """
    if order not in EULER_ORDERS:
        raise ValueError(f"Euler order must be one of {sorted(EULER_ORDERS)}; got {order!r}")
    e1, e2 = _euler_pair(_unit_quaternions(q), order)
    out = np.where((np.abs(e1).sum(-1) > np.abs(e2).sum(-1))[..., None], e2, e1)
    if not compatible or out.ndim < 2:
        return out
    two_pi = 2.0 * np.pi
    for t in range(1, out.shape[0]):
        prev = out[t - 1]
        c1 = e1[t] - two_pi * np.floor((e1[t] - prev) / two_pi + 0.5)
        c2 = e2[t] - two_pi * np.floor((e2[t] - prev) / two_pi + 0.5)
        d1, d2 = np.abs(c1 - prev).sum(-1), np.abs(c2 - prev).sum(-1)
        out[t] = np.where((d1 > d2)[..., None], c2, c1)
    return out


def quaternion_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, ..., 4) -> Blender rotation_axis_angle (N, ..., 4) angle, x, y, z; continuous.

    Along axis 0 (time) the axis keeps its side (a flip becomes a negated angle) and the
    angle its branch; where the rotation is the identity the axis stays the previous one
    (Blender's +Y on the first frame).
    """
    q = _unit_quaternions(q)
    shape = q.shape
    q = q.reshape((shape[0] if q.ndim > 1 else 1, -1, 4))
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = q[..., 1:] / np.maximum(s, 1e-300)[..., None]
    still = s < 1e-12
    prev = np.broadcast_to([0.0, 1.0, 0.0], axis[0].shape)
    for t in range(q.shape[0]):
        axis[t][still[t]] = prev[still[t]]
        if t:
            flip = np.einsum("ni,ni->n", axis[t], prev) < 0.0
            axis[t][flip] *= -1.0
            angle[t][flip] *= -1.0
        prev = axis[t]
    angle = np.unwrap(angle, axis=0)
    return np.concatenate([angle[..., None], axis], axis=-1).reshape(shape)


# ---- the static plan: what each bone aims at -------------------------------------------------
@dataclass
class _Aim:
    rest: np.ndarray                  # rest vector (3,) in armature space
    pairs: tuple[tuple[int, int], ...]  # (a, b): target J[b] - J[a]; two = cross; none = parent
    ramp: tuple[float, float] = (0.0, 0.0)


@dataclass
class _BonePlan:
    primary: _Aim
    secondary: _Aim | None = None
    aim_bone: int = -1  # rig bone whose head the primary points at (-1: own tail or finger)


def _target(joints: np.ndarray, aim: _Aim) -> np.ndarray:
    vecs = [joints[:, b] - joints[:, a] for a, b in aim.pairs]
    return vecs[0] if len(vecs) == 1 else np.cross(vecs[0], vecs[1])


class _Model:
    """Model-side topology with the coincident joints found in the data."""

    def __init__(self, skeleton: Skeleton, joints: np.ndarray, tol: float | None):
        self.skel = skeleton
        self.parents = np.asarray(skeleton.parents)
        j = skeleton.num_joints
        self.children = [[] for _ in range(j)]
        for c, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(c)
        self.ancestors = []
        for c in range(j):
            p = self.parents[c]
            self.ancestors.append((self.ancestors[p] | {p}) if p >= 0 else set())
        self.subtree = np.ones(j, dtype=np.int64)
        for c in range(j - 1, 0, -1):
            self.subtree[self.parents[c]] += self.subtree[c]
        self.legs = [self._leg(side) for side in SIDES]
        self.leg_length = self._leg_lengths(joints)
        if tol is None:
            legs = [x for x in self.leg_length if x is not None]
            if legs:
                tol = COINCIDENT_FRACTION * float(np.mean(legs))
            else:
                extent = np.median(np.ptp(joints, axis=1).max(axis=-1))
                tol = 0.01 * float(extent)
        self.tol = tol
        bone = np.linalg.norm(joints[:, 1:] - joints[:, self.parents[1:]], axis=-1)
        self.coincident = np.concatenate([[False], np.median(bone, axis=0) <= tol])
        self.chest = self._lca(skeleton.index(skeleton.left_shoulder),
                               skeleton.index(skeleton.right_shoulder))

    def _lca(self, a: int, b: int) -> int:
        common = (self.ancestors[a] | {a}) & (self.ancestors[b] | {b})
        return max(common)

    def _leg(self, side: str) -> list[int] | None:
        hip = self.skel.index(self.skel.left_hip if side == "left" else self.skel.right_hip)
        best = None
        for foot in self.skel.feet:
            f = self.skel.index(foot)
            if hip in self.ancestors[f]:
                path = [f]
                while path[-1] != hip:
                    path.append(int(self.parents[path[-1]]))
                if best is None or len(path) < len(best):
                    best = path[::-1]
        return best

    def _leg_lengths(self, joints: np.ndarray) -> list[float | None]:
        out = []
        for path in self.legs:
            if path is None:
                out.append(None)
                continue
            seg = np.linalg.norm(np.diff(joints[:, path], axis=1), axis=-1).sum(axis=1)
            out.append(float(np.median(seg)))
        return out

    def effective_children(self, j: int) -> list[int]:
        """Children of j, each coincident child replaced by its own effective children."""
        out = []
        for c in self.children[j]:
            out.extend(self.effective_children(c) if self.coincident[c] else [c])
        return out

    def primary_child(self, j: int) -> int | None:
        """The child joint a bone at j aims at (spine up from the hips, neck from the chest)."""
        kids = self.effective_children(j)
        if self.skel.joint_names[j] in (self.skel.left_wrist, self.skel.right_wrist):
            side = "left" if self.skel.joint_names[j] == self.skel.left_wrist else "right"
            idx = _hand_joints(self.skel, side)[0]
            if idx is not None and j in self.ancestors[idx]:
                return idx
        if not kids:
            return None
        toward_chest = [k for k in kids if k == self.chest or k in self.ancestors[self.chest]]
        if toward_chest:
            return toward_chest[0]
        if j == self.chest:
            shoulders = {self.skel.index(self.skel.left_shoulder),
                         self.skel.index(self.skel.right_shoulder)}
            kids = [k for k in kids if not any(k == s or k in self.ancestors[s] for s in shoulders)]
            if not kids:
                return None
        return max(kids, key=lambda k: self.subtree[k])  # first of the largest subtrees

    def primary_path(self, j: int) -> list[int]:
        path, k = [], self.primary_child(j)
        while k is not None:
            path.append(k)
            k = self.primary_child(k)
        return path


def _side_prefix(side: str) -> tuple[str, str]:
    return ("Left", "L") if side == "left" else ("Right", "R")


def _hand_joints(skel: Skeleton, side: str) -> tuple[int | None, list[int]]:
    """(index base joint, thumb joints nearest the wrist first) of one hand, by name."""
    full, short = _side_prefix(side)
    names = skel.joint_names
    index = f"{full}HandIndex1" if f"{full}HandIndex1" in names else None
    thumbs = [n for n in (f"{full}HandThumb1", f"{full}HandThumbEnd", f"{full}HandThumb3End", f"{short}ThumbEnd")
              if n in names]
    return (skel.index(index) if index else None), [skel.index(n) for n in thumbs]


def finger_direction_joints(skel: Skeleton, side: str, finger: str) -> tuple[int, int] | None:
    """Model joints (from, to) whose direction a finger chain follows; None without hands."""
    full, short = _side_prefix(side)
    names = skel.joint_names
    base = f"{full}Hand{finger.capitalize()}"
    for end in (f"{base}End", f"{base}3End"):  # remocap names the end site after the third joint
        if base + "1" in names and end in names:
            return skel.index(base + "1"), skel.index(end)
    if finger == "thumb":
        if f"{short}ThumbEnd" in names:
            wrist = skel.left_wrist if side == "left" else skel.right_wrist
            return skel.index(wrist), skel.index(f"{short}ThumbEnd")
        return None
    index = (f"{full}HandIndex1", f"{full}HandIndex1End")
    if all(n in names for n in index):
        return skel.index(index[0]), skel.index(index[1])
    return None


class _Planner:
    """Builds the per-bone plans from the rig rest pose, the mapping and the model topology."""

    def __init__(self, rest: RigRest, bone_joint: np.ndarray, model: _Model,
                 fingers: Sequence[FingerChain]):
        self.rest, self.map, self.model = rest, bone_joint, model
        b = rest.num_bones
        self.ancestors: list[set[int]] = []
        depth = np.zeros(b, dtype=np.int64)
        for i, p in enumerate(rest.parents):
            self.ancestors.append((self.ancestors[p] | {p}) if p >= 0 else set())
            depth[i] = depth[p] + 1 if p >= 0 else 0
        self.depth = depth
        self.by_joint: dict[int, list[int]] = {}
        for i, j in enumerate(bone_joint):
            if j >= 0:
                self.by_joint.setdefault(int(j), []).append(i)
        self.chains = {(c.side, c.finger): c for c in fingers}
        extent = np.ptp(np.concatenate([rest.heads, rest.tails]), axis=0).max()
        self.eps = 1e-6 * max(float(extent), 1e-12)

    def bone_for(self, k: int, under: int | None) -> int:
        """Rig bone mapped to joint k, nearest descendant of `under` first, then any."""
        cands = self.by_joint.get(k, [])
        below = [c for c in cands if under is not None and under in self.ancestors[c]]
        pick = below or cands
        return min(pick, key=lambda c: self.depth[c]) if pick else -1

    def vec(self, b: int, point: np.ndarray) -> np.ndarray | None:
        v = point - self.rest.heads[b]
        return v if np.linalg.norm(v) > self.eps else None

    def aim(self, b: int, j: int) -> tuple[_Aim, int] | None:
        path = self.model.primary_path(j)
        for k in path:
            c = self.bone_for(k, b)
            v = None if c < 0 else self.vec(b, self.rest.heads[c])
            if v is not None:
                return _Aim(v, ((j, k),)), c
        if path:
            return _Aim(self.rest.tails[b] - self.rest.heads[b], ((j, path[0]),)), -1
        return None

    def plans(self) -> list[_BonePlan | None]:
        rest, model, skel = self.rest, self.model, self.model.skel
        out: list[_BonePlan | None] = [None] * rest.num_bones
        for b, j in enumerate(self.map):
            if j >= 0:
                found = self.aim(b, int(j))
                if found is not None:
                    out[b] = _BonePlan(found[0], aim_bone=found[1])
        root = skel.index(skel.root)
        lhip, rhip = skel.index(skel.left_hip), skel.index(skel.right_hip)
        lsh, rsh = (self._shoulder_joint(skel.index(n))
                    for n in (skel.left_shoulder, skel.right_shoulder))
        upper = {skel.index(skel.left_arm[0]), skel.index(skel.right_arm[0]), lhip, rhip}
        wrists = {skel.index(skel.left_wrist): "left", skel.index(skel.right_wrist): "right"}
        for b, j in enumerate(self.map):
            j = int(j)
            if j < 0:
                continue
            if j in (root, model.chest):
                line = (lhip, rhip) if j == root else (lsh, rsh)
                self._add_line(out, b, line)
            elif j in wrists:
                self._plan_wrist(out, b, j, wrists[j])
            elif j in upper and out[b] is not None and out[b].aim_bone >= 0:
                self._add_plane(out, b)
        self._plan_arm_branch(out, (lsh, rsh))
        self._plan_fingers(out)
        return out

    def _shoulder_joint(self, shoulder: int) -> int:
        """The first joint from the chest toward `shoulder` that is off its parent and has a
        bone (ReMoCap: the clavicle, which the chest carries rigidly; CMU: the upper arm)."""
        path, k = [], shoulder
        while k >= 0 and k != self.model.chest:
            path.append(k)
            k = int(self.model.parents[k])
        for k in reversed(path):
            if not self.model.coincident[k] and self.bone_for(k, None) >= 0:
                return k
        return shoulder

    def _plan_arm_branch(self, out: list, line: tuple[int, int]) -> None:
        """Shoulder-line twist on the rig bone the arm chains hang from, where that is not the
        bone mapped to the model chest or one below it: Mixamo Spine2 under Neck = the CMU
        Spine1, or no bone mapped to the chest at all (ReMoCap Spine3). Unmapped, it keeps its
        parent's aim and turns about its axis to the first mapped bone on the way up to the
        chest, so that bone's head stays put. (The hips need no such step: the root moves the
        bone mapped to the model root, so legs hang from it or below and follow its twist.)"""
        chest = self.bone_for(self.model.chest, None)
        root = self.bone_for(self.model.skel.index(self.model.skel.root), None)
        l, r = (self.bone_for(k, None) for k in line)
        if min(l, r) < 0:
            return
        common = (self.ancestors[l] | {l}) & (self.ancestors[r] | {r})
        branch = max(common, key=lambda c: self.depth[c]) if common else -1
        if branch < 0 or root not in self.ancestors[branch]:
            return  # never turn the hips by the shoulder line
        if chest >= 0 and (branch == chest or chest in self.ancestors[branch]):
            return  # arms on the chest bone or below it follow its twist already
        if out[branch] is None:  # unmapped: keep the parent's aim, take only the twist
            axis, k = None, chest
            while chest >= 0 and k != branch and k >= 0:
                if self.map[k] >= 0:
                    axis = self.vec(branch, self.rest.heads[k])
                k = int(self.rest.parents[k])
            if k != branch or axis is None:  # no mapped bone above it on the way to the chest
                axis = self.rest.tails[branch] - self.rest.heads[branch]
            out[branch] = _BonePlan(_Aim(axis, ()))
        self._add_line(out, branch, line)

    def _add_line(self, out: list, b: int, line: tuple[int, int]) -> None:
        l, r = (self.bone_for(k, None) for k in line)
        if l < 0 or r < 0:
            return
        rest_line = self.rest.heads[l] - self.rest.heads[r]
        aim = _Aim(rest_line, ((line[1], line[0]),), SECONDARY_RAMP)
        if out[b] is None:  # nothing to aim at (e.g. a chest without neck joint): the line leads
            out[b] = _BonePlan(aim)
        elif _sin_between(out[b].primary.rest, rest_line) > SECONDARY_RAMP[1]:
            out[b].secondary = aim

    def _add_plane(self, out: list, b: int) -> None:
        c = out[b].aim_bone
        if out[c] is None:
            return
        first, second = out[b].primary, out[c].primary
        if _sin_between(first.rest, second.rest) < REST_BEND_MIN:
            return  # straight rest limb: minimal swing
        normal = np.cross(first.rest, second.rest)
        out[b].secondary = _Aim(normal, first.pairs + second.pairs, LIMB_BEND_RAMP)

    def _plan_wrist(self, out: list, b: int, j: int, side: str) -> None:
        index, thumbs = _hand_joints(self.model.skel, side)
        if index is None:
            return
        point = None
        c = self.bone_for(index, b)
        if c >= 0:
            point = self.rest.heads[c]
        elif (side, "index") in self.chains:
            point = self.rest.heads[self.chains[(side, "index")].bones[0]]
        v = None if point is None else self.vec(b, point)
        if v is None:
            v = self.rest.tails[b] - self.rest.heads[b]
        out[b] = _BonePlan(_Aim(v, ((j, index),)), aim_bone=c)
        thumbs = [t for t in thumbs if not self.model.coincident[t]]
        if not thumbs:
            return
        t = thumbs[0]
        point = None
        c = self.bone_for(t, b)
        chain = self.chains.get((side, "thumb"))
        if c >= 0:
            point = self.rest.heads[c]
        elif chain is not None:
            is_base = self.model.skel.joint_names[t].endswith("1")
            point = self.rest.heads[chain.bones[0]] if is_base else self.rest.tails[chain.bones[-1]]
        v = None if point is None else self.vec(b, point)
        if v is not None and _sin_between(out[b].primary.rest, v) > SECONDARY_RAMP[1]:
            out[b].secondary = _Aim(v, ((j, t),), SECONDARY_RAMP)

    def _plan_fingers(self, out: list) -> None:
        rest = self.rest
        for chain in self.chains.values():
            pair = finger_direction_joints(self.model.skel, chain.side, chain.finger)
            if pair is None:
                continue  # the model has no joints for this finger: keep the rest pose
            for i, b in enumerate(chain.bones):
                v = None
                if i + 1 < len(chain.bones):
                    nxt = chain.bones[i + 1]
                    if b in self.ancestors[nxt]:
                        v = self.vec(b, rest.heads[nxt])
                if v is None:
                    v = rest.tails[b] - rest.heads[b]
                out[b] = _BonePlan(_Aim(v, (pair,)))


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
def _solve(dp: np.ndarray, plan: _BonePlan, joints: np.ndarray) -> np.ndarray:
    """Delta rotation (N, 4) of one bone: swing from the parent's delta, then the twist."""
    if plan.primary.pairs:
        t = _target(joints, plan.primary)
        ds = _qmul(_qbetween(_qrot(dp, plan.primary.rest), t), dp)
    else:  # no aim of its own: the parent's delta carries the primary
        t, ds = _qrot(dp, np.broadcast_to(plan.primary.rest, dp[:, 1:].shape)), dp
    sec = plan.secondary
    if sec is None:
        return ds
    s = _target(joints, sec)
    if len(sec.pairs) == 1:
        sin = _sin_between(t, s)
    else:  # bend normal: |a x b| / (|a| |b|) of the two limb segments
        a, b = (joints[:, q] - joints[:, p] for p, q in sec.pairs)
        sin = np.linalg.norm(s, axis=-1) / np.maximum(
            np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-300)
    u, nt = _unit(t)
    p = _qrot(ds, sec.rest)
    p = p - np.einsum("ni,ni->n", p, u)[:, None] * u
    q = s - np.einsum("ni,ni->n", s, u)[:, None] * u
    theta = np.arctan2(np.einsum("ni,ni->n", u, np.cross(p, q)), np.einsum("ni,ni->n", p, q))
    w = _ramp(sin, *sec.ramp) * (nt > 0.0)
    return _qmul(_qaxis_angle(u, w * _continuous_twist(theta, w)), ds)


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
    model = _Model(skeleton, joints, coincident_tol)
    planner = _Planner(rest, bone_joint, model, fingers)
    plans = planner.plans()
    root_joint = skeleton.index(skeleton.root)
    root = planner.bone_for(root_joint, None)

    scale = _height_scale(model, planner)
    target_root = joints[:, root_joint]
    height = target_root @ up
    target_root = target_root + ((scale - 1.0) * height)[:, None] * up

    qrest = _qfrom_matrix(rest.rest_rotations)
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
            local = _qrot(_qconj(dp), target_root - base) - offset
            location = local @ rest.rest_rotations[b]
            head[b] = target_root
        else:
            head[b] = base + _qrot(dp, offset)
        if plans[b] is None:
            delta[b] = dp
            continue
        delta[b] = _solve(dp, plans[b], joints)
        qr = qrest[b]
        loc = _qmul(_qmul(_qconj(qr), _qmul(_qconj(dp), delta[b])), qr)
        rotations[:, b] = loc / np.linalg.norm(loc, axis=-1, keepdims=True)
    rotations[0] *= np.where(rotations[0, :, :1] < 0.0, -1.0, 1.0)
    rotations = make_compatible(rotations)
    return RetargetResult(rotations=rotations, root_location=location, root_index=int(root),
                          height_scale=float(scale))


def _height_scale(model: _Model, planner: _Planner) -> float:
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


# ---- forward kinematics with Blender's pose semantics -----------------------------------------
def _rest_matrices(rest: RigRest) -> np.ndarray:
    m = np.tile(np.eye(4), (rest.num_bones, 1, 1))
    m[:, :3, :3] = rest.rest_rotations
    m[:, :3, 3] = rest.heads
    return m


def posed_matrices(rest: RigRest, result: RetargetResult) -> np.ndarray:
    """(N, B, 4, 4) armature-space pose matrices (Blender PoseBone.matrix) after `result`."""
    q = np.asarray(result.rotations, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (rest.num_bones, 4):
        raise ValueError(f"result.rotations must have shape (frames, {rest.num_bones}, 4); "
                         f"got {q.shape}")
    n = q.shape[0]
    if np.shape(result.root_location) != (n, 3):
        raise ValueError(f"result.root_location must have shape ({n}, 3); "
                         f"got {np.shape(result.root_location)}")
    rest_m = _rest_matrices(rest)
    basis = np.tile(np.eye(4), (n, rest.num_bones, 1, 1))
    basis[:, :, :3, :3] = _qmatrix(q / np.linalg.norm(q, axis=-1, keepdims=True))
    basis[:, result.root_index, :3, 3] = result.root_location
    out = np.empty((n, rest.num_bones, 4, 4))
    for b in range(rest.num_bones):
        p = int(rest.parents[b])
        if p < 0:
            out[:, b] = rest_m[b] @ basis[:, b]
        else:
            offset = np.linalg.inv(rest_m[p]) @ rest_m[b]
            out[:, b] = out[:, p] @ offset @ basis[:, b]
    return out


def posed_heads(rest: RigRest, result: RetargetResult) -> np.ndarray:
    """(N, B, 3) armature-space head positions after applying result (Blender pose semantics)."""
    return posed_matrices(rest, result)[:, :, :3, 3]


# ---- benchmark -------------------------------------------------------------------------------
def _bench_case(frames: int, seed: int = 0):
    """A 60-bone CMU-topology rig (a bone per joint, 3-bone finger chains) and random poses."""
    from .skeleton import preset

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
    local = _qaxis_angle(axis / np.maximum(ang, 1e-12)[..., None], ang)
    g[:, 0], pos[:, 0] = local[:, 0], rng.normal(size=(frames, 3))
    for c in range(1, j):
        p = skel.parents[c]
        g[:, c] = _qmul(g[:, p], local[:, c])
        pos[:, c] = pos[:, p] + _qrot(g[:, p], offsets[c])
    return rest, np.array(bj), pos, skel, chains


def bench_retarget(frames: int = 1000, repeats: int = 3) -> float:
    """Print and return the best seconds to retarget `frames` frames onto a ~60-bone rig."""
    rest, bj, joints, skel, chains = _bench_case(frames)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        retarget(rest, bj, joints, skel, chains)
        best = min(best, time.perf_counter() - t0)
    print(f"retarget: {frames} frames x {rest.num_bones} bones: {best:.3f} s")
    return float(best)


if __name__ == "__main__":
    bench_retarget()
