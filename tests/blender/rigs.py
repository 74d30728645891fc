"""Armatures of several naming conventions built in code, and a keyed actor motion.

- `build_cmu_rig`: CMU BVH joint names and the CMU skeleton's offsets (as Blender's BVH importer
  lays them out: head at the joint, tail at the mean of the children), Euler rotation modes.
- `build_mixamo_rig`: `mixamorig:` names with full finger chains, other proportions, stored like
  an FBX import: bones in centimetres, Y-up data, object rotated 90 degrees about X, scale 0.01.
- `build_rigify_rig`: Rigify deform bones (`DEF-`, `.L/.R`), A-pose arms, twist segments,
  palm bones between hand and fingers, and non-zero bone rolls.
All face -Y in the world with their left on +X (Blender's front view convention).
"""
from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

from model_core.skeleton import preset
from rig_layouts import mixamo_layout as _mixamo_layout
from rig_layouts import renames as _renames
from rig_layouts import rigify_layout as _rigify_layout

from remos_blender.rig_builder import CMU_UNIT_M, build_cmu_rig  # noqa: F401  (re-exported)
from remos_blender.rig_builder import build_bones as _build
from remos_blender.rig_builder import new_armature as _new_armature


def build_mixamo_rig(name: str = "Mixamo", location=(0.0, 0.0, 0.0)) -> bpy.types.Object:
    """A Mixamo-named rig stored like an FBX import (cm, Y-up data, rotated X 90, scale 0.01)."""
    obj = _new_armature(name, location)
    bones = [(n, p, Vector(h), Vector(t), 0.0) for n, p, h, t in _mixamo_layout()]
    _build(obj, bones)
    obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    bpy.context.view_layer.update()
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def build_rigify_rig(name: str = "Rigify", location=(0.0, 0.0, 0.0)) -> bpy.types.Object:
    """Rigify deform bones (DEF-, .L/.R), A-pose, twist segments, palms, rolls; metres."""
    obj = _new_armature(name, location)
    _build(obj, [(n, p, Vector(h), Vector(t), roll) for n, p, h, t, roll in _rigify_layout()])
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


# ---- a keyed actor motion -----------------------------------------------------------------
def _rot(axis, degrees: float) -> Matrix:
    return Matrix.Rotation(math.radians(degrees), 3, Vector(axis))


def _lower_arm(rest_dir: Vector, side_down_deg: float = 25.0) -> Matrix:
    """Rotation taking an arm's rest direction to hang `side_down_deg` from straight down."""
    down = Vector((0, 0, -1))
    axis = rest_dir.cross(down)
    angle = rest_dir.angle(down) - math.radians(side_down_deg)
    return Matrix.Rotation(angle, 3, axis.normalized()) if axis.length > 1e-6 else Matrix.Identity(3)


def actor_pose(t: float, reach: float, rest_dirs: dict[str, Vector]) -> dict[str, Matrix]:
    """World-space rotations (relative to rest) of the main bones at time t (seconds)."""
    w = 2.0 * math.pi * 1.0 * t  # one stride per second
    X, Z = (1, 0, 0), (0, 0, 1)
    out = {"Hips": _rot(Z, 6.0 * math.sin(w)), "Spine": _rot(Z, -8.0 * math.sin(w)) @ _rot(X, -4.0),
           "Head": _rot(X, 8.0 * math.sin(2 * w))}
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        swing = 25.0 * math.sin(w) * sign
        thigh = _rot(X, -swing)
        knee = max(0.0, 45.0 * math.sin(w + (0.0 if sign > 0 else math.pi) + 1.2))
        shin = _rot(X, knee) @ thigh
        out[f"{side}UpLeg"], out[f"{side}Leg"] = thigh, shin
        out[f"{side}Foot"] = _rot(X, -0.5 * knee) @ shin
        arm_swing = -20.0 * math.sin(w) * sign
        elbow = 25.0
        if side == "Right":  # the right arm reaches forward and up as `reach` goes 0 -> 1
            arm_swing = (1 - reach) * arm_swing - 80.0 * reach
            elbow = (1 - reach) * elbow + 5.0 * reach
        lower = _lower_arm(rest_dirs[f"{side}Arm"])
        upper = _rot(X, arm_swing) @ lower
        out[f"{side}Arm"] = upper
        out[f"{side}ForeArm"] = _rot(X, -elbow) @ upper
        out[f"{side}Hand"] = _rot(X, -10.0) @ out[f"{side}ForeArm"]
    return out


def key_actor_motion(obj, frames, fps: float | None = None, speed: float = 1.2) -> None:
    """Key a walk forward (-Y) with arm swing and a right-arm reach on `frames` (keyframe_insert)."""
    from remos_blender.rig_mapping import bone_names_parent_first, resolve_mapping

    frames = list(frames)
    fps = fps or bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    mapping = resolve_mapping(obj, preset("cmu"))
    role = {bone: joint for joint, bone in mapping.joint_to_bone.items()
            if joint not in mapping.tail_joints}
    mw3 = obj.matrix_world.to_3x3()
    to_arm = mw3.normalized().inverted()   # world rotation -> armature rotation (no scale)
    bones = obj.data.bones
    rest = {b.name: b.matrix_local.to_3x3().normalized() for b in bones}
    rest_dirs = {}
    for joint in ("LeftArm", "RightArm"):
        b = bones[mapping.joint_to_bone[joint]]
        rest_dirs[joint] = (mw3 @ (b.tail_local - b.head_local)).normalized()
    root = bones[mapping.joint_to_bone["Hips"]]
    order = bone_names_parent_first(obj)
    for i, frame in enumerate(frames):
        t = i / fps
        reach = min(1.0, max(0.0, (t - 0.5 * len(frames) / fps) * 2.0))
        pose = actor_pose(t, reach, rest_dirs)
        delta: dict[str, Matrix] = {}
        for name in order:
            parent = bones[name].parent
            joint = role.get(name)
            if joint in pose:
                delta[name] = to_arm @ pose[joint] @ to_arm.inverted()
            else:
                delta[name] = delta[parent.name] if parent is not None else Matrix.Identity(3)
            dp = delta[parent.name] if parent is not None else Matrix.Identity(3)
            local = rest[name].inverted() @ dp.inverted() @ delta[name] @ rest[name]
            pb = obj.pose.bones[name]
            q = local.to_quaternion()
            if pb.rotation_mode == "QUATERNION":
                pb.rotation_quaternion = q
                pb.keyframe_insert("rotation_quaternion", frame=frame)
            else:
                pb.rotation_euler = q.to_euler(pb.rotation_mode)
                pb.keyframe_insert("rotation_euler", frame=frame)
        world_offset = Vector((0.0, -speed * t, 0.03 * math.sin(4 * math.pi * t)))
        arm_offset = mw3.inverted() @ world_offset
        pb = obj.pose.bones[root.name]
        pb.location = rest[root.name].inverted() @ arm_offset
        pb.keyframe_insert("location", frame=frame)


def build_renamed_rig(convention: str, name: str | None = None, location=(0.0, 0.0, 0.0)
                      ) -> bpy.types.Object:
    """The Mixamo layout renamed to Unreal mannequin ("unreal") or SMPL-X ("smplx") names."""
    obj = build_mixamo_rig(name or convention, location)
    table = _renames(convention)
    for bone in list(obj.data.bones):
        core = bone.name.split(":", 1)[1]
        bone.name = table.get(core, core)
    return obj


def all_rigs() -> dict[str, bpy.types.Object]:
    """One rig of each convention, side by side."""
    return {"cmu": build_cmu_rig(location=(0, 0, 0)), "mixamo": build_mixamo_rig(location=(2, 0, 0)),
            "rigify": build_rigify_rig(location=(-2, 0, 0))}


def quaternion_angle_deg(a: Quaternion, b: Quaternion) -> float:
    """Angle between two rotations in degrees."""
    return math.degrees(a.rotation_difference(b).angle)
