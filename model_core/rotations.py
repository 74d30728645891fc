"""Rotation helpers, pure numpy: quaternions (w, x, y, z), Blender's Euler and axis-angle modes,
BVH-style Euler matrices, and rotations between vectors. Vectorized over leading axes.
"""
from __future__ import annotations

import numpy as np

# ---- quaternion helpers (w, x, y, z), vectorized over leading axes --------------------------
def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def qconj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def qmatrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) -> rotation matrices (..., 3, 3)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def qfrom_matrix(m: np.ndarray) -> np.ndarray:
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


def unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v / |v|, |v|) along the last axis (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-300), n[..., 0]


def qbetween(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking direction a onto direction b (identity where b is zero)."""
    a, _ = unit(a)
    b, nb = unit(b)
    c = np.einsum("...i,...i->...", a, b)
    q = np.concatenate([(1.0 + c)[..., None], np.cross(a, b)], axis=-1)
    opposite = 1.0 + c < 1e-10
    if opposite.any():  # 180 degrees: any axis perpendicular to a
        ref = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        axis, _ = unit(np.cross(a, ref))
        q[opposite] = np.concatenate([np.zeros_like(c)[..., None], axis], -1)[opposite]
    q, _ = unit(q)
    q[nb < 1e-300] = (1.0, 0.0, 0.0, 0.0)
    return q


def qaxis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions for rotations by `angle` (radians) about unit `axis`."""
    return np.concatenate([np.cos(angle / 2)[..., None], axis * np.sin(angle / 2)[..., None]], -1)


def smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 below lo, 1 above hi, a smooth cubic between."""
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def sin_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|sin| of the angle between vectors a and b (0 for zero vectors)."""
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
    r = qmatrix(q)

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


# ---- rotation matrices (BVH Euler channels, degrees) ----------------------------------------
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """(..., 3, 3) right-handed rotations about X, Y or Z by angles in degrees."""
    a = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "Y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    elif axis == "Z":
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    else:
        raise ValueError(f"axis must be X, Y or Z, not {axis!r}")
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(degrees: np.ndarray, order: str) -> np.ndarray:
    """(..., k) angles for the axes in `order` (e.g. 'ZYX') -> R = R_c1 @ R_c2 @ ... (..., 3, 3)."""
    degrees = np.asarray(degrees, dtype=np.float64)
    out = np.broadcast_to(np.eye(3), degrees.shape[:-1] + (3, 3)).copy()
    for k, axis in enumerate(order):
        out = out @ axis_rotation(axis, degrees[..., k])
    return out


def matrix_to_euler(rot: np.ndarray, order: str) -> np.ndarray:
    """Inverse of `euler_to_matrix` for three distinct axes; (..., 3, 3) -> (..., 3) degrees."""
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must use X, Y and Z once each, not {order!r}")
    a, b, c = (_AXIS[x] for x in order)
    s = 1.0 if (b - a) % 3 == 1 else -1.0  # +1 for cyclic orders (XYZ, YZX, ZXY)
    sin_b = np.clip(s * rot[..., a, c], -1.0, 1.0)
    beta = np.arcsin(sin_b)
    alpha = np.arctan2(-s * rot[..., b, c], rot[..., c, c])
    gamma = np.arctan2(-s * rot[..., a, b], rot[..., a, a])
    locked = np.abs(sin_b) > 1.0 - 1e-9  # gimbal lock: only alpha +- gamma is defined
    if np.any(locked):
        alpha = np.where(locked, np.arctan2(s * rot[..., c, b], rot[..., b, b]), alpha)
        gamma = np.where(locked, 0.0, gamma)
    return np.degrees(np.stack([alpha, beta, gamma], axis=-1))


def matrix_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) smallest rotations taking unit vectors a to unit vectors b (both (F, 3))."""
    v = np.cross(a, b)
    c = np.einsum("fi,fi->f", a, b)
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    opposite = c < -1.0 + 1e-9
    denom = np.where(opposite, 1.0, 1.0 + c)[:, None, None]
    out = np.eye(3) + k + k @ k / denom
    if np.any(opposite):  # 180 degrees about any axis perpendicular to a
        helper = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        axis = np.cross(a, helper)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        flip = 2.0 * axis[:, :, None] * axis[:, None, :] - np.eye(3)
        out = np.where(opposite[:, None, None], flip, out)
    return out


def best_rotation(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations best taking unit vectors a (F, K, 3) to b (F, K, 3), weights (F, K)."""
    h = np.einsum("fk,fki,fkj->fij", w, a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(u.shape[:-2] + (3,))
    fix[:, 2] = np.where(d == 0, 1.0, d)
    return np.swapaxes(vt, -1, -2) @ (fix[:, :, None] * np.swapaxes(u, -1, -2))
