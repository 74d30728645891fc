"""Procedural actor performances: the demo's (walk up, reach out, shake hands, step back) and a
steady walk (for measuring how a reactor walks beside a walking actor).

This is an animator's blocking made by code (not mocap): joint positions of the `cmu`
skeleton in model space (Y-up, metres, facing +Z) from its rest offsets and a handful of
per-joint global rotations driven by simple curves.
"""
from __future__ import annotations

import numpy as np

from .skeleton import CMU_REST_OFFSETS_M, Skeleton, preset


def _rx(deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = 1
    out[..., 1, 1], out[..., 1, 2], out[..., 2, 1], out[..., 2, 2] = c, -s, s, c
    return out


def _ry(deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 1, 1] = 1
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2] = c, s, -s, c
    return out


def _rz(deg: float | np.ndarray) -> np.ndarray:
    a = np.radians(np.asarray(deg, dtype=float))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 2, 2] = 1
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    return out


def _smooth(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before t0, 1 after t1, smoothstep between."""
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def handshake_actor(fps: float = 30.0, seconds: float = 6.0) -> tuple[np.ndarray, Skeleton]:
    """(F, J, 3) cmu-skeleton positions: walk 0.6 m forward, right-hand shake, step back."""
    t = np.arange(int(round(seconds * fps))) / fps
    # where the body is: forward walk (0-2 s), stand, step back (4.6-6 s)
    walking = np.clip(_smooth(t, 0.0, 0.3) - _smooth(t, 1.7, 2.0), 0, 1)
    back = np.clip(_smooth(t, 4.6, 4.9) - _smooth(t, 5.7, 6.0), 0, 1)
    reach = _smooth(t, 1.9, 2.6) - _smooth(t, 4.0, 4.6)              # right arm up and down
    shake = 9.0 * np.sin((t - 2.7) * 2 * np.pi * 2.2) * _smooth(t, 2.6, 2.8) * (1 - _smooth(t, 3.8, 4.0))
    return _perform(t, fps, 0.34 * walking - 0.28 * back, np.clip(walking + back, 0, 1), reach, shake)


def walking_actor(fps: float = 30.0, seconds: float = 8.0, speed: float = 1.1) -> tuple[np.ndarray, Skeleton]:
    """(F, J, 3) cmu-skeleton positions: a steady forward walk at `speed` m/s (0.5 s ramps)."""
    t = np.arange(int(round(seconds * fps))) / fps
    walking = np.clip(_smooth(t, 0.0, 0.5) - _smooth(t, seconds - 0.5, seconds), 0, 1)
    zero = np.zeros_like(t)
    return _perform(t, fps, speed * walking, walking, zero, zero, knee_degrees=55.0)


def _perform(t: np.ndarray, fps: float, speed: np.ndarray, amount: np.ndarray, reach: np.ndarray,
             shake: np.ndarray, knee_degrees: float = 35.0) -> tuple[np.ndarray, Skeleton]:
    """Positions from a forward speed curve (m/s), gait amount, right-arm reach and shake."""
    skel = preset("cmu")
    z = np.concatenate([[0.0], np.cumsum(speed[1:] / fps)])
    stride = 0.55 + 0.35 * np.clip(np.abs(speed) - 0.34, 0, None)   # longer strides when faster
    gait = np.cumsum(np.abs(speed) / fps / stride) * 2 * np.pi       # one cycle per stride
    swing = 22.0 * np.sin(gait) * amount
    knee_l = knee_degrees * np.clip(np.sin(gait + np.pi / 2), 0, None) * amount
    knee_r = knee_degrees * np.clip(np.sin(gait - np.pi / 2), 0, None) * amount
    hips = np.stack([np.zeros_like(t), 0.93 + 0.015 * np.cos(2 * gait) * amount, z], axis=-1)

    eye = np.broadcast_to(np.eye(3), t.shape + (3, 3))
    pelvis = _ry(4.0 * np.sin(gait) * amount)
    torso = pelvis @ _rx(-3.0 * reach)
    rot = {name: pelvis for name in ("Hips", "LHipJoint", "RHipJoint", "LowerBack")}
    rot.update({n: torso for n in ("Spine", "Spine1", "Neck", "Neck1", "Head", "LeftShoulder", "RightShoulder")})
    rot["LeftUpLeg"] = pelvis @ _rx(-swing)
    rot["LeftLeg"] = pelvis @ _rx(-swing + knee_l)
    rot["LeftFoot"] = rot["LeftToeBase"] = pelvis @ _rx(0.3 * knee_l)
    rot["RightUpLeg"] = pelvis @ _rx(swing)
    rot["RightLeg"] = pelvis @ _rx(swing + knee_r)
    rot["RightFoot"] = rot["RightToeBase"] = pelvis @ _rx(0.3 * knee_r)
    left_arm = torso @ _rx(0.8 * swing) @ _rz(-72.0)
    rot["LeftArm"] = left_arm
    rot["LeftForeArm"] = rot["LeftHand"] = rot["LeftHandIndex1"] = torso @ _rx(0.8 * swing - 15.0) @ _rz(-72.0)
    raise_deg = -0.8 * swing * (1 - reach) - 60.0 * reach
    lower = 72.0 + 10.0 * reach
    rot["RightArm"] = torso @ _rx(raise_deg) @ _rz(lower)
    fore = torso @ _rx(raise_deg - 15.0 * (1 - reach) - 35.0 * reach + shake) @ _rz(lower)
    rot["RightForeArm"] = fore
    rot["RightHand"] = rot["RightHandIndex1"] = fore @ _rx(-10.0 * reach * np.ones_like(t))

    out = np.zeros((len(t), skel.num_joints, 3))
    for j, name in enumerate(skel.joint_names):
        p = skel.parents[j]
        if p < 0:
            out[:, j] = hips
            continue
        parent_rot = rot.get(skel.joint_names[p], eye)
        out[:, j] = out[:, p] + parent_rot @ CMU_REST_OFFSETS_M[name]
    return out, skel
