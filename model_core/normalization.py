"""Window normalization (paper Sec. 5.1 plus yaw canonicalization) and its exact inverse.

World positions (Y-up, metres) of both people become:
- body joints relative to an origin, rotated about Y so the actor faces +Z on the window's
  first frame. The origin (`data.origin`) is either the actor's root on every frame
  (`"per_frame"`, the paper) or the actor's first-frame root projected on the floor
  (`"first_frame_ground"`): heights stay floor-relative and the actor's root motion over the
  window stays visible to the network;
- hand joints relative to their own person's wrist, with the same rotation.
Per-joint mean/std statistics then standardize what the networks see; with
`model.root_relative` the body joints are first taken relative to their person's root
(`root_relative`), so the statistics describe the pose and the placement separately.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skeleton import Skeleton

UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class WindowFrame:
    """The transform of one window: per-frame origin (actor root) and one yaw angle."""

    origin: np.ndarray  # (N, 3) actor root in world space
    yaw: float          # radians about +Y, applied after subtracting the origin

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation world -> model (about +Y)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def facing_direction(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Horizontal unit forward vector per frame from hip and shoulder lines, (N, 3)."""
    across = (positions[..., skeleton.index(skeleton.left_hip), :]
              - positions[..., skeleton.index(skeleton.right_hip), :]
              + positions[..., skeleton.index(skeleton.left_shoulder), :]
              - positions[..., skeleton.index(skeleton.right_shoulder), :])
    forward = np.cross(across, UP)
    forward[..., 1] = 0.0
    norm = np.linalg.norm(forward, axis=-1, keepdims=True)
    return forward / np.maximum(norm, 1e-8)


ORIGINS = ("per_frame", "first_frame_ground")


def window_frame(actor_world: np.ndarray, skeleton: Skeleton, origin: str = "per_frame") -> WindowFrame:
    """The canonical frame of a window from the actor's world joints (N, J, 3).

    origin: "per_frame" (the actor root on every frame) or "first_frame_ground" (the actor
    root of frame 0 on the floor plane y = 0, the same for all frames).
    """
    check_positions(actor_world, skeleton, "actor")
    fwd = facing_direction(actor_world[0], skeleton)
    yaw = -float(np.arctan2(fwd[0], fwd[2]))
    root = actor_world[:, skeleton.index(skeleton.root)]
    if origin == "per_frame":
        return WindowFrame(origin=root.copy(), yaw=yaw)
    if origin == "first_frame_ground":
        ground = np.array([root[0, 0], 0.0, root[0, 2]])
        return WindowFrame(origin=np.repeat(ground[None], len(root), axis=0), yaw=yaw)
    raise ValueError(f"window origin must be one of {list(ORIGINS)}, not {origin!r}")


def check_positions(positions: np.ndarray, skeleton: Skeleton, who: str) -> None:
    """Raise ValueError unless positions is a finite (N, J, 3) array for this skeleton."""
    arr = np.asarray(positions)
    if arr.ndim != 3 or arr.shape[1:] != (skeleton.num_joints, 3):
        raise ValueError(
            f"{who} positions must have shape (frames, {skeleton.num_joints}, 3) for skeleton "
            f"{skeleton.name!r}; got {arr.shape}")
    if arr.shape[0] < 1:
        raise ValueError(f"{who} positions have no frames")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr).all(axis=-1))[0]
        raise ValueError(f"{who} positions contain NaN or inf (first at frame {bad[0]}, "
                         f"joint {skeleton.joint_names[bad[1]]!r})")


def to_model(world: np.ndarray, frame: WindowFrame, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """World joints (..., N, J, 3) -> (body (..., N, J_B, 3), hands (..., N, J_H, 3))."""
    rot = frame.rotation
    body_world = world[..., skeleton.body_indices, :]
    body = (body_world - frame.origin[:, None, :]) @ rot.T
    wrists = body_world[..., skeleton.hand_wrist_in_body, :]
    hands = (world[..., skeleton.hand_indices, :] - wrists) @ rot.T
    return body.astype(np.float32), hands.astype(np.float32)


def to_world(body: np.ndarray, hands: np.ndarray, frame: WindowFrame, skeleton: Skeleton) -> np.ndarray:
    """Exact inverse of `to_model`: (..., N, J_B, 3) and (..., N, J_H, 3) -> (..., N, J, 3)."""
    rot = frame.rotation
    body_world = body @ rot + frame.origin[:, None, :]
    out = np.zeros(body.shape[:-2] + (skeleton.num_joints, 3), dtype=np.float64)
    out[..., skeleton.body_indices, :] = body_world
    if skeleton.num_hand:
        wrists = body_world[..., skeleton.hand_wrist_in_body, :]
        out[..., skeleton.hand_indices, :] = hands @ rot + wrists
    return out


def _copy(x):
    """A copy of a numpy array or torch tensor."""
    return x.copy() if isinstance(x, np.ndarray) else x.clone()


def _frame_mean(x, axis: int):
    """Mean over `axis` of a numpy array or torch tensor, kept as a size-1 axis."""
    return x.mean(axis=axis, keepdims=True) if isinstance(x, np.ndarray) else x.mean(dim=axis, keepdim=True)


def _moved_feet(layout, root: int, feet, sign: float):
    """`layout` with the `feet` joints moved by sign * (the root minus its window mean on the floor
    plane); numpy arrays or torch tensors (..., N, J, 3)."""
    track = layout[..., root:root + 1, :]
    floor_plane = (UP == 0).astype(np.float32)
    centre = _frame_mean(track, -3) * (floor_plane if isinstance(layout, np.ndarray) else layout.new_tensor(floor_plane))
    out = _copy(layout)
    out[..., feet, :] = layout[..., feet, :] + sign * (track - centre)
    return out


def window_feet(layout, root: int, feet):
    """Root-relative layout (..., N, J, 3) -> the `feet` joints put back in window space, minus the
    window's mean root on the floor plane (x, z); their heights stay floor-relative."""
    return _moved_feet(layout, root, feet, 1.0)


def from_window_feet(layout, root: int, feet):
    """Exact inverse of `window_feet` (the root is the same in both layouts)."""
    return _moved_feet(layout, root, feet, -1.0)


# the window-mean position of a `foot_velocity` foot is scaled by this beside its per-frame steps, so
# that one per-joint standardization suits both (CMU windows: positions std ~0.2 m, steps ~0.026 m)
FOOT_ANCHOR_SCALE = 0.1
FLOOR_AXES = np.nonzero(UP == 0)[0].tolist()


def foot_velocity(layout, feet):
    """Window-feet layout (..., N, J, 3) -> each foot's floor-plane coordinates as per-frame steps
    (frame n >= 1: the step from n - 1 to n; frame 0: FOOT_ANCHOR_SCALE x the window-mean
    position), heights unchanged; numpy or torch. A planted foot's steps are zero."""
    out = _copy(layout)
    for axis in FLOOR_AXES:
        track = layout[..., feet, axis]                                   # (..., N, F)
        steps = _copy(track)
        steps[..., 1:, :] = track[..., 1:, :] - track[..., :-1, :]
        steps[..., :1, :] = FOOT_ANCHOR_SCALE * _frame_mean(track, -2)
        out[..., feet, axis] = steps
    return out


def from_foot_velocity(layout, feet):
    """Exact inverse of `foot_velocity` (up to rounding)."""
    out = _copy(layout)
    for axis in FLOOR_AXES:
        steps = layout[..., feet, axis]
        walked = _copy(steps)
        walked[..., :1, :] = 0.0
        walked = walked.cumsum(axis=-2) if isinstance(walked, np.ndarray) else walked.cumsum(dim=-2)
        out[..., feet, axis] = walked - _frame_mean(walked, -2) + steps[..., :1, :] / FOOT_ANCHOR_SCALE
    return out


def root_relative(body, root: int):
    """(..., J, 3) body joints -> the root joint as it is, every other joint minus the root."""
    out = body - body[..., root:root + 1, :]
    out[..., root, :] = body[..., root, :]
    return out


def from_root_relative(layout, root: int):
    """Exact inverse of `root_relative`."""
    out = layout + layout[..., root:root + 1, :]
    out[..., root, :] = layout[..., root, :]
    return out


@dataclass(frozen=True)
class Stats:
    """Per-joint, per-axis mean and std of one stage's positions in the network's layout
    (model space, or root-relative for a `model.root_relative` body)."""

    mean: np.ndarray  # (J, 3)
    std: np.ndarray   # (J, 3)

    @classmethod
    def identity(cls, joints: int) -> "Stats":
        """No standardization (an untrained model)."""
        return cls(np.zeros((joints, 3), np.float32), np.ones((joints, 3), np.float32))

    @classmethod
    def fit(cls, samples: np.ndarray, floor: float = 1e-3) -> "Stats":
        """Fit from (..., J, 3) samples; std floored so constant joints stay finite."""
        flat = samples.reshape(-1, samples.shape[-2], 3)
        return cls(flat.mean(0).astype(np.float32),
                   np.maximum(flat.std(0), floor).astype(np.float32))


YUP_FROM_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def yup_from_zup(points: np.ndarray) -> np.ndarray:
    """Blender world (Z-up, -Y forward) -> model space (Y-up, +Z forward)."""
    return np.asarray(points) @ YUP_FROM_ZUP.T


def zup_from_yup(points: np.ndarray) -> np.ndarray:
    """Model space (Y-up) -> Blender world (Z-up)."""
    return np.asarray(points) @ YUP_FROM_ZUP
