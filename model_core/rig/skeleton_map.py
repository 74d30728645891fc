"""Joint positions of one skeleton preset expressed on another (pure numpy), e.g. a CMU actor
for a model of the `remocap` skeleton, and the model's output back on the CMU skeleton.

cmu -> remocap:
- legs, arms, hips, head: the joints of the same name; toe ends 6 cm ahead of the toes;
- spine: Spine3 (where the clavicles attach) is CMU's Spine1, Spine..Spine2 lie on CMU's
  Hips-Spine-Spine1 polyline at 1/4, 1/2, 3/4 of its length, Spine4 halfway up to Neck1,
  Neck is CMU's Neck1, HeadEnd 15 cm above Head along the neck; clavicles start a fifth of
  the way from the chest to the shoulder joint;
- hands: CMU has only the wrist, a hand axis (HandIndex1 -> HandIndex1End) and the thumb tip.
  The released hand network expects the actor's 10 finger joints relative to the wrist, so
  they come from a relaxed-hand template placed in the frame those three points give
  (fingers along the hand axis, thumb side from the thumb tip, curled a little toward the
  palm) and moving with the actor's wrist. Zeros (all fingers on the wrist) were the other
  choice; the release never saw such hands in training.
remocap -> cmu: the inverse correspondence (CMU Spine on remocap Spine2, Spine1/Neck on
Spine3, Neck1 on Neck; the CMU hand axis on the index finger, the thumb on the thumb).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..skeleton import Skeleton

# relaxed right/left hand, metres, in (along the hand, toward the thumb, toward the palm)
HAND_TEMPLATE = {
    "Pinky1": (0.080, -0.035, 0.0), "Pinky3End": (0.135, -0.045, 0.025),
    "Ring1": (0.088, -0.015, 0.0), "Ring3End": (0.160, -0.020, 0.030),
    "Middle1": (0.092, 0.005, 0.0), "Middle3End": (0.170, 0.005, 0.030),
    "Index1": (0.090, 0.025, 0.0), "Index3End": (0.160, 0.035, 0.025),
    "Thumb1": (0.025, 0.030, 0.010), "Thumb3End": (0.070, 0.075, 0.020),
}
TOE_END_M = 0.06
HEAD_END_M = 0.15


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _along(points: list[np.ndarray], fraction: float) -> np.ndarray:
    """(F, 3) point at `fraction` of the arc length of a per-frame polyline of (F, 3) points."""
    seg = np.stack([np.linalg.norm(b - a, axis=-1) for a, b in zip(points, points[1:])], axis=-1)
    target = fraction * seg.sum(-1)
    out = points[-1].copy()
    done = np.zeros(target.shape, dtype=bool)
    walked = np.zeros_like(target)
    for k, (a, b) in enumerate(zip(points, points[1:])):
        inside = ~done & (walked + seg[:, k] >= target)
        w = np.where(seg[:, k] > 0, (target - walked) / np.maximum(seg[:, k], 1e-12), 0.0)[:, None]
        out = np.where(inside[:, None], a + w * (b - a), out)
        done |= inside
        walked = walked + seg[:, k]
    return out


def hand_frame(wrist: np.ndarray, axis_tip: np.ndarray, thumb_tip: np.ndarray, side: str) -> np.ndarray:
    """(F, 3, 3) rows: along the hand, toward the thumb, toward the palm."""
    along = _unit(axis_tip - wrist)
    thumb = thumb_tip - wrist
    across = _unit(thumb - np.sum(thumb * along, axis=-1, keepdims=True) * along)
    palm = np.cross(along, across) * (1.0 if side == "Left" else -1.0)
    return np.stack([along, across, palm], axis=-2)


def cmu_to_remocap(pos: np.ndarray, source: Skeleton, target: Skeleton) -> np.ndarray:
    """(F, 31, 3) cmu joints -> (F, 49, 3) remocap joints (see the module docstring)."""
    at = lambda name: pos[:, source.index(name)]
    out = np.zeros((pos.shape[0], target.num_joints, 3))
    put = lambda name, value: out.__setitem__((slice(None), target.index(name)), value)
    for name in ("Hips", "Head"):
        put(name, at(name))
    for side in ("Left", "Right"):
        for part in ("UpLeg", "Leg", "Foot", "ToeBase", "Arm", "ForeArm", "Hand"):
            put(side + part, at(side + part))
        ahead = at(f"{side}ToeBase") - at(f"{side}Foot")
        ahead[:, 1] = 0.0
        put(f"{side}ToeBaseEnd", at(f"{side}ToeBase") + TOE_END_M * _unit(ahead))
        put(f"{side}Shoulder", at("Spine1") + 0.2 * (at(f"{side}Arm") - at("Spine1")))
        wrist = at(f"{side}Hand")
        frame = hand_frame(wrist, at(f"{side}HandIndex1End"), at(f"{side[0]}ThumbEnd"), side)
        put(f"{side}HandWrist", wrist)
        for joint, local in HAND_TEMPLATE.items():
            put(f"{side}Hand{joint}", wrist + np.asarray(local) @ frame)
    spine = [at("Hips"), at("Spine"), at("Spine1")]
    for name, fraction in (("Spine", 0.25), ("Spine1", 0.5), ("Spine2", 0.75)):
        put(name, _along(spine, fraction))
    put("Spine3", at("Spine1"))
    put("Spine4", 0.5 * (at("Spine1") + at("Neck1")))
    put("Neck", at("Neck1"))
    put("HeadEnd", at("Head") + HEAD_END_M * _unit(at("Head") - at("Neck1")))
    return out


def remocap_to_cmu(pos: np.ndarray, source: Skeleton, target: Skeleton) -> np.ndarray:
    """(F, 49, 3) remocap joints -> (F, 31, 3) cmu joints (bone directions, not CMU lengths)."""
    at = lambda name: pos[:, source.index(name)]
    pick = {"Hips": "Hips", "LHipJoint": "Hips", "RHipJoint": "Hips", "LowerBack": "Hips",
            "Spine": "Spine2", "Spine1": "Spine3", "Neck": "Spine3", "Neck1": "Neck", "Head": "Head",
            "LeftShoulder": "Spine3", "RightShoulder": "Spine3"}
    for side in ("Left", "Right"):
        for part in ("UpLeg", "Leg", "Foot", "ToeBase", "Arm", "ForeArm", "Hand"):
            pick[side + part] = side + part
        pick.update({f"{side}HandIndex1": f"{side}HandIndex1", f"{side}HandIndex1End": f"{side}HandIndex3End",
                     f"{side[0]}ThumbEnd": f"{side}HandThumb3End"})
    return np.stack([at(pick[name]) for name in target.joint_names], axis=1)


SKELETON_MAPS: dict[tuple[str, str], Callable[[np.ndarray, Skeleton, Skeleton], np.ndarray]] = {
    ("cmu", "remocap"): cmu_to_remocap, ("remocap", "cmu"): remocap_to_cmu}


def can_map(source: Skeleton, target: Skeleton) -> bool:
    """Whether positions of `source` can be expressed on `target`."""
    return source.name == target.name or (source.name, target.name) in SKELETON_MAPS


def map_positions(positions: np.ndarray, source: Skeleton, target: Skeleton) -> np.ndarray:
    """(..., F, J_source, 3) -> (..., F, J_target, 3); ValueError for a pair with no map."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape[-2:] != (source.num_joints, 3):
        raise ValueError(f"positions must end in ({source.num_joints}, 3) for skeleton {source.name!r}; "
                         f"got {pos.shape}")
    if source.name == target.name:
        return pos.copy()
    fn = SKELETON_MAPS.get((source.name, target.name))
    if fn is None:
        raise ValueError(f"no map from skeleton {source.name!r} to {target.name!r}; known: "
                         f"{sorted(SKELETON_MAPS)}")
    flat = pos.reshape((-1,) + pos.shape[-3:]) if pos.ndim > 3 else pos[None]
    out = np.stack([fn(p, source, target) for p in flat])
    return out.reshape(pos.shape[:-2] + (target.num_joints, 3))
