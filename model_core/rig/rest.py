"""The rig-side types of retargeting: a rig's rest pose, its finger chains, and a solved pose."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..skeleton import FINGERS

SIDES = ("left", "right")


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
