"""Forward kinematics with Blender's pose semantics: what a rig shows for a RetargetResult."""
from __future__ import annotations

import numpy as np

from .rest import RetargetResult, RigRest
from ..rotations import qmatrix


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
    basis[:, :, :3, :3] = qmatrix(q / np.linalg.norm(q, axis=-1, keepdims=True))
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
