"""SoMoF 3DPW two-person windows: `test_in.json`, shape (windows, 2, 30, 39), metres, ~15 fps.

Research data (3DPW is non-commercial): evaluation and loader tests only, never shipped weights.

The source does not document the joint order. Verified from the file itself (85 windows,
170 person tracks, `tests/core/test_datasets.py` re-checks it):
- Exactly rigid pairs (per-track std of the distance 0.0 in every track): 0-1, 0-2, 2-4, 1-3,
  3-5, 7-9, 9-11, 8-10, 10-12: two hips, two hip-knee-ankle chains, two shoulder-elbow-wrist
  chains (mean lengths: hips 0.12 m, thigh 0.38, shin 0.40, upper arm 0.25, forearm 0.25).
- Mean heights (y up): 0/1 0.25, 2/3 -0.10, 4/5 -0.48, 6 0.80, 7/8 0.74, 9/10 0.53, 11/12 0.41.
- Joint 6 is rigid to nothing, sits 0.07 m above the shoulder midpoint and 0.18-0.20 m from
  each shoulder, centred left-right: a neck (base of the head), not the head centre.
- Sides: with even joints taken as left, the facing direction cross(hip0 - hip1, up) puts
  the knees in front of the hip-ankle line on 99.8 % (left) and 99.5 % (right) of frames and
  the elbows behind the shoulder-wrist line on ~90 %, as anatomy requires; the odd-as-left
  reading would bend every knee backwards. (Pelvis velocity agrees only weakly, 61 % of
  moving frames, because 3DPW is in a moving camera's frame.) If the file's frame were
  mirrored (left-handed), the anatomical sides would be swapped; positions alone cannot tell,
  and a mirrored motion is still a valid one.
So the order is: 0 LeftHip, 1 RightHip, 2 LeftKnee, 3 RightKnee, 4 LeftAnkle, 5 RightAnkle,
6 Neck, 7 LeftShoulder, 8 RightShoulder, 9 LeftElbow, 10 RightElbow, 11 LeftWrist,
12 RightWrist; the `somof` preset adds Pelvis (hip midpoint) in front of them.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..skeleton import Skeleton

SOMOF_FPS = 15.0
SOMOF_JOINTS = (
    "LeftHip", "RightHip", "LeftKnee", "RightKnee", "LeftAnkle", "RightAnkle", "Neck",
    "LeftShoulder", "RightShoulder", "LeftElbow", "RightElbow", "LeftWrist", "RightWrist",
)


class SomofError(ValueError):
    """The SoMoF file is missing or not in the expected shape."""


def load_somof_raw(path: str | Path) -> np.ndarray:
    """The file as an array (windows, 2, frames, 13, 3) in the file's joint order."""
    path = Path(path)
    if not path.is_file():
        raise SomofError(f"SoMoF file {path} does not exist (expected 3DPW test_in.json)")
    try:
        data = np.asarray(json.loads(path.read_text()), dtype=np.float64)
    except (json.JSONDecodeError, ValueError, TypeError) as exc:
        raise SomofError(f"{path}: not a JSON array of numbers: {exc}") from None
    if data.ndim != 4 or data.shape[1] != 2 or data.shape[3] != 3 * len(SOMOF_JOINTS):
        raise SomofError(f"{path}: expected shape (windows, 2 people, frames, 39), got {data.shape}")
    if not np.isfinite(data).all():
        raise SomofError(f"{path}: contains NaN or inf")
    return data.reshape(data.shape[:3] + (len(SOMOF_JOINTS), 3))


def with_pelvis(raw: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """Prepend a synthesized Pelvis (midpoint of the hips): names and (..., 14, 3)."""
    pelvis = 0.5 * (raw[..., 0:1, :] + raw[..., 1:2, :])
    return ("Pelvis",) + SOMOF_JOINTS, np.concatenate([pelvis, raw], axis=-2)


def somof_windows(path: str | Path, skeleton: Skeleton) -> np.ndarray:
    """(windows, 2, frames, J, 3) world metres in `skeleton`'s joint order (the somof preset)."""
    names, arr = with_pelvis(load_somof_raw(path))
    lookup = {n: i for i, n in enumerate(names)}
    missing = [n for n in skeleton.joint_names if n not in lookup]
    if missing:
        raise SomofError(f"skeleton {skeleton.name!r} needs joints the 3DPW data does not have: "
                         f"{missing}; 3DPW has {list(names)}. Use data.skeleton = \"somof\".")
    return arr[..., [lookup[n] for n in skeleton.joint_names], :]
