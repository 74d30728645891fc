"""A BVH hierarchy as a rig (pure numpy): its real rest pose, a RigRest for `retarget`, and BVH
channels from a retarget result, so a BVH is written with the same solver the add-on bakes with.

BVH conventions as in `motion.bvh` (Y-up file space, rest orientations = the file axes, Euler
channels in degrees applied in the listed order). Position channels replace a joint's OFFSET on
their axis; files that key every joint (6 channels each) put the bone offsets there, so their
all-zero rest pose collapses to a point. The real rest pose takes those translations from the
first frame instead (bones are rigid, so any frame has them).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..motion.bvh import BvhError, BvhMotion, BvhSkeleton
from .hierarchy import RigHierarchy
from .rest import FingerChain, RetargetResult, RigRest
from ..rotations import matrix_to_euler, qmatrix

TAIL_FALLBACK = 0.1  # of the rig's size: the bone length given to a bone with no child offset
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def rest_offsets(motion: BvhMotion) -> np.ndarray:
    """(J, 3) file-unit offsets of the real rest pose: non-root position channels from frame 0."""
    sk = motion.skeleton
    offsets = np.array(sk.offsets, dtype=np.float64)
    if motion.num_frames == 0:
        return offsets
    for j, sl in enumerate(sk.channel_slices()):
        if sk.parents[j] < 0:
            continue
        for k, name in enumerate(sk.channels[j]):
            if name.endswith("position"):
                offsets[j, _AXIS[name[0]]] = motion.motion[0, sl.start + k]
    return offsets


def has_position_channels(skeleton: BvhSkeleton) -> bool:
    """Whether any joint below the root keys its translation (its rest pose collapses)."""
    return any(p >= 0 and any(c.endswith("position") for c in ch)
               for p, ch in zip(skeleton.parents, skeleton.channels))


def rest_heads(skeleton: BvhSkeleton, offsets: np.ndarray | None = None) -> np.ndarray:
    """(J, 3) rest positions (file units, root at its offset) from parent offsets."""
    offsets = np.asarray(skeleton.offsets if offsets is None else offsets, dtype=np.float64)
    heads = np.zeros_like(offsets)
    for j, p in enumerate(skeleton.parents):
        heads[j] = offsets[j] + (heads[p] if p >= 0 else 0.0)
    return heads


def bvh_hierarchy(motion: BvhMotion, scale: float = 1.0) -> RigHierarchy:
    """The file's hierarchy for the mapping: every joint (end sites too) at its real rest
    position (metres with `scale`), no tails (a BVH leaf's end is its end site)."""
    sk = motion.skeleton
    return RigHierarchy(tuple(sk.names), tuple(sk.parents), rest_heads(sk, rest_offsets(motion)) * scale)


@dataclasses.dataclass(frozen=True)
class BvhRig:
    """A BVH hierarchy as retarget bones: every joint that is not an end site is a bone."""

    skeleton: BvhSkeleton
    offsets: np.ndarray         # (J, 3) real rest offsets, file units
    scale: float                # metres per file unit
    rest: RigRest               # bones in metres, file axes (Y-up)
    bones: tuple[int, ...]      # BVH joint index of each bone

    def finger_chains(self, finger_bones: dict[tuple[str, str], tuple[str, ...]]) -> list[FingerChain]:
        """FingerChains for a mapping's finger bones {(side, finger): BVH joint names base to tip}."""
        index = {n: b for b, n in enumerate(self.rest.bone_names)}
        chains = []
        for (side, finger), names in finger_bones.items():
            bones = tuple(index[n] for n in names if n in index)
            if bones:
                chains.append(FingerChain(side, finger, bones))
        return chains


def bvh_rig(skeleton: BvhSkeleton, scale: float, offsets: np.ndarray | None = None) -> BvhRig:
    """The retarget rig of a BVH hierarchy with real rest `offsets` (default: its OFFSETs): heads
    at its joints, tails at the end site or the mean of the children off the joint, a rest
    frame whose +Y runs along the bone (metres)."""
    sk = skeleton
    offsets = np.array(sk.offsets if offsets is None else offsets, dtype=np.float64)
    heads = rest_heads(sk, offsets) * scale
    bones = tuple(j for j in range(sk.num_joints) if not sk.end_sites[j])
    if not bones:
        raise BvhError("the BVH has no joints, only end sites")
    size = max(float(np.ptp(heads, axis=0).max()), 1e-9)
    index = {j: b for b, j in enumerate(bones)}
    parents, tails = [], []
    for j in bones:
        parents.append(index[sk.parents[j]] if sk.parents[j] >= 0 else -1)
        kids = [c for c in sk.children(j) if np.linalg.norm(heads[c] - heads[j]) > 1e-6 * size]
        ends = [c for c in kids if sk.end_sites[c]]
        tail = heads[ends[0]] if ends else (np.mean(heads[kids], axis=0) if kids else None)
        if tail is None or np.linalg.norm(tail - heads[j]) < 1e-6 * size:
            tail = heads[j] + np.array([0.0, TAIL_FALLBACK * size, 0.0])
        tails.append(tail)
    bone_heads, tails = heads[list(bones)], np.array(tails)
    return BvhRig(sk, offsets, float(scale), RigRest(tuple(sk.names[j] for j in bones), np.array(parents),
                                                      bone_heads, tails, _frames_along(tails - bone_heads)), bones)


def _frames_along(vectors: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations whose +Y column is along each vector (the rest frame of a bone)."""
    y = vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
    ref = np.where(np.abs(y[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    z = np.cross(ref, y)
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([np.cross(y, z), y, z], axis=-1)


def motion_from_retarget(rig: BvhRig, result: RetargetResult, frame_time: float) -> BvhMotion:
    """BVH channels for the rig's own hierarchy that pose it as `result` does (Blender pose
    semantics): a bone's BVH rotation is R_rest @ L @ R_rest^T, the root moves to its posed
    head; other position channels keep the real rest offsets."""
    sk, rest = rig.skeleton, rig.rest
    q = np.asarray(result.rotations, dtype=np.float64)
    frames = q.shape[0]
    local = np.tile(np.eye(3), (frames, sk.num_joints, 1, 1))
    rots = rest.rest_rotations
    local[:, list(rig.bones)] = np.einsum("bij,fbjk,blk->fbil", rots, qmatrix(q), rots)
    # the posed root moves by its head's offset from rest; a root joint without position
    # channels passes that on to the nearest ancestor that has them (unmapped, so unrotated)
    root_bone = result.root_index
    shift = (result.root_location @ rots[root_bone].T) / rig.scale                  # (F, 3) file units
    carrier = rig.bones[root_bone]
    while carrier >= 0 and not any(c.endswith("position") for c in sk.channels[carrier]):
        carrier = sk.parents[carrier]
    motion = np.zeros((frames, sk.num_channels))
    for j, sl in enumerate(sk.channel_slices()):
        names = sk.channels[j]
        order = "".join(c[0] for c in names if c.endswith("rotation"))
        angles = None
        if order:
            if len(order) != 3:
                if not np.allclose(local[:, j], np.eye(3), atol=1e-6):
                    raise BvhError(f"joint {sk.names[j]!r} has only {len(order)} rotation channel(s) "
                                   "and cannot take the rotation the reactor needs")
                angles = np.zeros((frames, len(order)))
            else:
                angles = np.degrees(np.unwrap(np.radians(matrix_to_euler(local[:, j], order)), axis=0))
        translation = rig.offsets[j] + (shift if j == carrier else 0.0) + np.zeros((frames, 3))
        k = 0
        for n, name in enumerate(names):
            if name.endswith("position"):
                motion[:, sl.start + n] = translation[:, _AXIS[name[0]]]
            else:
                motion[:, sl.start + n] = angles[:, k]
                k += 1
    return BvhMotion(sk, float(frame_time), motion)
