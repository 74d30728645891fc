"""Reading joint tracks out of the scene (evaluated depsgraph) and converting units and axes.

Positions are read from the EVALUATED armature on every frame, so constraints, IK, NLA and
drivers count, and pass through the object's world matrix (object scale such as 0.01 from FBX
imports included). Model joints with no bone of their own are filled in by
`model_core.rig.mapping.fill_missing_joints` (coincident joints on their parent, others between
their mapped neighbours or beyond the parent's bone).
"""
from __future__ import annotations

import bpy
import numpy as np
from model_core.normalization import yup_from_zup, zup_from_yup
from model_core.rig.mapping import joints_from_bones
from model_core.skeleton import Skeleton

from .anim_compat import action_keyed_frames, current_action
from .rig_mapping import MappingError, RigMapping, joint_specs


# ---- units, axes, time --------------------------------------------------------------------
def _unit_scale(scene) -> float:
    scene = scene if scene is not None else bpy.context.scene
    scale = float(scene.unit_settings.scale_length)
    return scale if scale > 0 else 1.0


def to_model_space(points_blender_world: np.ndarray, scene=None) -> np.ndarray:
    """Blender world (Z-up, scene units) -> model space (Y-up, metres)."""
    return yup_from_zup(np.asarray(points_blender_world, dtype=np.float64)) * _unit_scale(scene)


def from_model_space(points_model: np.ndarray, scene=None) -> np.ndarray:
    """Model space (Y-up, metres) -> Blender world (Z-up, scene units)."""
    return zup_from_yup(np.asarray(points_model, dtype=np.float64)) / _unit_scale(scene)


def scene_fps(scene) -> float:
    """The scene's frame rate (fps / fps_base)."""
    return float(scene.render.fps) / float(scene.render.fps_base)


def animation_range(obj) -> tuple[int, int] | None:
    """(first, last) whole frames the object's animation spans: the keys of its action for it
    and its unmuted NLA strips; None when it has neither."""
    ad = getattr(obj, "animation_data", None)
    if ad is None:
        return None
    frames = action_keyed_frames(current_action(obj), obj)
    ends = [frames[0], frames[-1]] if frames else []
    for track in ad.nla_tracks:
        if not track.mute:
            for strip in track.strips:
                if not strip.mute:
                    ends += [int(np.floor(strip.frame_start)), int(np.ceil(strip.frame_end))]
    return (min(ends), max(ends)) if ends else None


# ---- reading ------------------------------------------------------------------------------
def _depsgraph_scene(depsgraph_or_context):
    if depsgraph_or_context is None:
        depsgraph_or_context = bpy.context
    if isinstance(depsgraph_or_context, bpy.types.Depsgraph):
        return depsgraph_or_context, depsgraph_or_context.scene
    return depsgraph_or_context.evaluated_depsgraph_get(), depsgraph_or_context.scene


def _check_range(frame_start: int, frame_end: int) -> None:
    if int(frame_end) < int(frame_start):
        raise ValueError(f"the frame range {frame_start}-{frame_end} is empty: set the end "
                         "frame to at least the start frame")


def _read_frames(depsgraph_or_context, obj, mapping: RigMapping, skeleton: Skeleton,
                 frames) -> np.ndarray:
    """(len(frames), J, 3) world positions; the scene's frame is restored afterwards."""
    if obj is None or obj.type != "ARMATURE":
        raise MappingError(f"{getattr(obj, 'name', obj)!r} is not an armature object")
    depsgraph, scene = _depsgraph_scene(depsgraph_or_context)
    bone_index = {name: i for i, name in enumerate(obj.pose.bones.keys())}
    absent = sorted({b for b in mapping.joint_to_bone.values() if b not in bone_index})
    if absent:
        raise MappingError(f"armature {obj.name!r} has no bones {absent} any more; "
                           "detect the mapping again in the ReMoS panel")
    nb = len(bone_index)
    heads = np.empty((len(frames), nb, 3), dtype=np.float64)
    tails = np.empty_like(heads)
    buf = np.empty(nb * 3, dtype=np.float32)
    frame, subframe = scene.frame_current, scene.frame_subframe
    try:
        for i, f in enumerate(frames):
            scene.frame_set(int(f))
            ev = obj.evaluated_get(depsgraph)
            mw = np.array(ev.matrix_world, dtype=np.float64)
            ev.pose.bones.foreach_get("head", buf)
            heads[i] = buf.reshape(nb, 3) @ mw[:3, :3].T + mw[:3, 3]
            ev.pose.bones.foreach_get("tail", buf)
            tails[i] = buf.reshape(nb, 3) @ mw[:3, :3].T + mw[:3, 3]
    finally:
        scene.frame_set(frame, subframe=subframe)
    return joints_from_bones(heads, tails, bone_index, mapping, skeleton)


def read_joint_tracks(depsgraph_or_context, obj, mapping: RigMapping, skeleton: Skeleton,
                      frame_start: int, frame_end: int) -> np.ndarray:
    """(F, J, 3) world positions (Blender Z-up, scene units) of the model's joints per frame."""
    _check_range(frame_start, frame_end)
    return _read_frames(depsgraph_or_context, obj, mapping, skeleton,
                        range(int(frame_start), int(frame_end) + 1))


def read_pins(obj, mapping: RigMapping, skeleton: Skeleton, bone_names, frame_start: int,
              frame_end: int, depsgraph_or_context=None) -> tuple[np.ndarray, np.ndarray]:
    """(mask (F, J), positions (F, J, 3) world): joints of pinned bones, every frame, as animated."""
    _check_range(frame_start, frame_end)
    bone_names = list(bone_names)
    unknown = [b for b in bone_names if b not in obj.data.bones]
    if unknown:
        raise MappingError(f"pinned bones {unknown} are not bones of {obj.name!r}: clear the "
                           "pins and pin again")
    pinned = {j for j, b in mapping.joint_to_bone.items() if b in set(bone_names)}
    positions = read_joint_tracks(depsgraph_or_context, obj, mapping, skeleton,
                                  frame_start, frame_end)
    mask = np.zeros(positions.shape[:2], dtype=bool)
    mask[:, [skeleton.index(j) for j in skeleton.joint_names if j in pinned]] = True
    return mask, positions


def constrained_joints(mapping: RigMapping, skeleton: Skeleton) -> np.ndarray:
    """(J,) bool: joints whose read position is exact (mapped, or coincident with a mapped one)."""
    ok = np.array([n in mapping.joint_to_bone for n in skeleton.joint_names])
    specs = joint_specs(skeleton)
    for j, name in enumerate(skeleton.joint_names):
        p = skeleton.parents[j]
        if specs[name].coincident and p >= 0:
            ok[j] = ok[p]
    return ok


def keyed_frame_constraints(obj, mapping: RigMapping, skeleton: Skeleton, frame_start: int,
                            frame_end: int, depsgraph_or_context=None
                            ) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Frames in range where the current action has keys, with all exact joints constrained there."""
    _check_range(frame_start, frame_end)
    f0, f1 = int(frame_start), int(frame_end)
    frames = [f for f in action_keyed_frames(current_action(obj), obj) if f0 <= f <= f1]
    n, J = f1 - f0 + 1, skeleton.num_joints
    mask = np.zeros((n, J), dtype=bool)
    positions = np.zeros((n, J, 3), dtype=np.float64)
    if frames:
        rows = np.array(frames) - f0
        positions[rows] = _read_frames(depsgraph_or_context, obj, mapping, skeleton, frames)
        mask[rows] = constrained_joints(mapping, skeleton)[None, :]
    return frames, mask, positions
