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

from remos_blender.rig_builder import CMU_UNIT_M, build_cmu_rig  # noqa: F401  (re-exported)
from remos_blender.rig_builder import build_bones as _build
from remos_blender.rig_builder import new_armature as _new_armature


def _mixamo_layout() -> list[tuple[str, str | None, tuple, tuple]]:
    """(name, parent, head, tail) in centimetres, Y-up, facing +Z (FBX data space)."""
    P = "mixamorig:"
    spec = [("Hips", None, (0, 100, 0), (0, 110, 0.5)), ("Spine", "Hips", (0, 110, 0.5), (0, 122, 0.5)),
            ("Spine1", "Spine", (0, 122, 0.5), (0, 135, 0)), ("Spine2", "Spine1", (0, 135, 0), (0, 150, -1)),
            ("Neck", "Spine2", (0, 150, -1), (0, 160, 1)), ("Head", "Neck", (0, 160, 1), (0, 180, 2)),
            ("HeadTop_End", "Head", (0, 180, 2), (0, 186, 2))]
    for s, sx in (("Left", 1.0), ("Right", -1.0)):
        def x(p, sx=sx):
            return (p[0] * sx, p[1], p[2])
        hand = (70, 145, -2)
        spec += [
            (f"{s}Shoulder", "Spine2", x((6, 145, -1)), x((17, 145, -2))),
            (f"{s}Arm", f"{s}Shoulder", x((17, 145, -2)), x((45, 145, -3))),
            (f"{s}ForeArm", f"{s}Arm", x((45, 145, -3)), x(hand)),
            (f"{s}Hand", f"{s}ForeArm", x(hand), x((79, 145, 0))),
            (f"{s}UpLeg", "Hips", x((9, 95, 0)), x((9, 52, 0.5))),
            (f"{s}Leg", f"{s}UpLeg", x((9, 52, 0.5)), x((9, 9, -2))),
            (f"{s}Foot", f"{s}Leg", x((9, 9, -2)), x((9, 1, 10))),
            (f"{s}ToeBase", f"{s}Foot", x((9, 1, 10)), x((9, 1, 18))),
            (f"{s}Toe_End", f"{s}ToeBase", x((9, 1, 18)), x((9, 1, 21))),
        ]
        fingers = {"Thumb": ((73, 143, 3), (3.0, -1.0, 2.5), (2.6, 2.2, 2.0)),
                   "Index": ((79, 145, 2.5), (1, 0, 0), (4.5, 3.0, 2.5)),
                   "Middle": ((79.5, 145, 0.5), (1, 0, 0), (4.8, 3.2, 2.6)),
                   "Ring": ((79, 145, -1.5), (1, 0, -0.05), (4.3, 3.0, 2.5)),
                   "Pinky": ((78, 145, -3.5), (1, 0, -0.1), (3.5, 2.4, 2.2))}
        for finger, (base, direction, lengths) in fingers.items():
            d = np.array(direction, float) / np.linalg.norm(direction)
            p = np.array(base, float)
            parent = f"{s}Hand"
            for k, length in enumerate(list(lengths) + [2.0], 1):
                q = p + d * length
                name = f"{s}Hand{finger}{k}"
                spec.append((name, parent, x(tuple(p)), x(tuple(q))))
                parent, p = name, q
    return [(P + n, (P + par) if par else None, h, t) for n, par, h, t in spec]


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


def _rigify_layout() -> list[tuple[str, str | None, tuple, tuple, float]]:
    """(name, parent, head, tail, roll) in metres, Z-up, facing -Y."""
    spine = [(0, 0.02, 1.00), (0, 0.02, 1.10), (0, 0.01, 1.22), (0, 0.02, 1.33), (0, 0.03, 1.46),
             (0, 0.01, 1.53), (0, 0.0, 1.59), (0, 0.01, 1.80)]
    spec = []
    parent = None
    for k in range(7):
        name = "DEF-spine" if k == 0 else f"DEF-spine.{k:03d}"
        spec.append((name, parent, spine[k], spine[k + 1], 0.0))
        parent = name
    for s, sx in (("L", 1.0), ("R", -1.0)):
        def x(p, sx=sx):
            return (p[0] * sx, p[1], p[2])
        r = sx  # mirrored rolls
        spec.append((f"DEF-pelvis.{s}", "DEF-spine", x((0, 0.02, 1.0)), x((0.12, -0.03, 1.08)), 0.3 * r))
        hip, knee, ankle = (0.10, 0.0, 0.96), (0.10, -0.025, 0.52), (0.10, 0.03, 0.08)
        mid_t = tuple((np.array(hip) + np.array(knee)) / 2)
        mid_s = tuple((np.array(knee) + np.array(ankle)) / 2)
        spec += [
            (f"DEF-thigh.{s}", "DEF-spine", x(hip), x(mid_t), 0.05 * r),
            (f"DEF-thigh.{s}.001", f"DEF-thigh.{s}", x(mid_t), x(knee), 0.05 * r),
            (f"DEF-shin.{s}", f"DEF-thigh.{s}.001", x(knee), x(mid_s), -0.1 * r),
            (f"DEF-shin.{s}.001", f"DEF-shin.{s}", x(mid_s), x(ankle), -0.1 * r),
            (f"DEF-foot.{s}", f"DEF-shin.{s}.001", x(ankle), x((0.10, -0.10, 0.02)), 0.2 * r),
            (f"DEF-toe.{s}", f"DEF-foot.{s}", x((0.10, -0.10, 0.02)), x((0.10, -0.17, 0.02)), 0.0),
        ]
        c45 = math.cos(math.radians(45.0))
        shoulder = (0.17, 0.03, 1.44)
        elbow = (0.17 + 0.28 * c45, 0.04, 1.44 - 0.28 * c45)
        wrist = (elbow[0] + 0.25 * c45, 0.03, elbow[2] - 0.25 * c45)
        mid_u = tuple((np.array(shoulder) + np.array(elbow)) / 2)
        mid_f = tuple((np.array(elbow) + np.array(wrist)) / 2)
        hand_dir = np.array([c45, 0.0, -c45])
        spec += [
            (f"DEF-shoulder.{s}", "DEF-spine.003", x((0.02, 0.0, 1.43)), x(shoulder), 0.8 * r),
            (f"DEF-upper_arm.{s}", f"DEF-shoulder.{s}", x(shoulder), x(mid_u), 1.2 * r),
            (f"DEF-upper_arm.{s}.001", f"DEF-upper_arm.{s}", x(mid_u), x(elbow), 1.2 * r),
            (f"DEF-forearm.{s}", f"DEF-upper_arm.{s}.001", x(elbow), x(mid_f), 1.0 * r),
            (f"DEF-forearm.{s}.001", f"DEF-forearm.{s}", x(mid_f), x(wrist), 1.0 * r),
            (f"DEF-hand.{s}", f"DEF-forearm.{s}.001", x(wrist), x(tuple(np.array(wrist) + hand_dir * 0.08)), 0.6 * r),
        ]
        # palm bones (hand -> finger bases), then three phalanges per finger
        side_dir = np.array([0.0, -1.0, 0.0])  # the palm's thumb side faces forward (-Y)
        w = np.array(wrist)
        fingers = (("thumb", -0.02, 0.035, (0.035, 0.03, 0.025)), ("f_index", -0.022, 0.09, (0.04, 0.025, 0.02)),
                   ("f_middle", -0.005, 0.095, (0.045, 0.028, 0.022)), ("f_ring", 0.012, 0.09, (0.04, 0.026, 0.02)),
                   ("f_pinky", 0.028, 0.08, (0.03, 0.02, 0.018)))
        for k, (finger, across, reach, lengths) in enumerate(fingers):
            base = w + hand_dir * reach + side_dir * across
            if finger == "thumb":
                parent, d = f"DEF-hand.{s}", (hand_dir * 0.6 + side_dir * 0.8)
            else:
                palm = f"DEF-palm.{k:02d}.{s}"
                spec.append((palm, f"DEF-hand.{s}", x(tuple(w + side_dir * across * 0.5)), x(tuple(base)), 0.4 * r))
                parent, d = palm, hand_dir
            d = d / np.linalg.norm(d)
            p = base
            for j, length in enumerate(lengths, 1):
                q = p + d * length
                name = f"DEF-{finger}.{j:02d}.{s}"
                spec.append((name, parent, x(tuple(p)), x(tuple(q)), 0.5 * r))
                parent, p = name, q
    return spec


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


def _renames(convention: str) -> dict[str, str]:
    """Mixamo core name (after `mixamorig:`) -> the convention's name, left side written out."""
    if convention == "unreal":
        body = {"Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_03",
                "Neck": "neck_01", "Head": "head", "HeadTop_End": "head_end"}
        side = {"Shoulder": "clavicle_{s}", "Arm": "upperarm_{s}", "ForeArm": "lowerarm_{s}",
                "Hand": "hand_{s}", "UpLeg": "thigh_{s}", "Leg": "calf_{s}", "Foot": "foot_{s}",
                "ToeBase": "ball_{s}", "Toe_End": "ball_end_{s}"}
        finger = "{f}_0{k}_{s}"
    elif convention == "smplx":
        body = {"Hips": "pelvis", "Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3",
                "Neck": "neck", "Head": "head", "HeadTop_End": "head_end"}
        side = {"Shoulder": "{side}_collar", "Arm": "{side}_shoulder", "ForeArm": "{side}_elbow",
                "Hand": "{side}_wrist", "UpLeg": "{side}_hip", "Leg": "{side}_knee",
                "Foot": "{side}_ankle", "ToeBase": "{side}_foot",
                "Toe_End": "{side}_foot_end"}
        finger = "{side}_{f}{k}"
    else:
        raise ValueError(f"no renaming for {convention!r}")
    out = dict(body)
    for s, sidename in (("Left", "left"), ("Right", "right")):
        for core, fmt in side.items():
            out[s + core] = fmt.format(s=sidename[0], side=sidename)
        for f in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            for k in (1, 2, 3, 4):
                out[f"{s}Hand{f}{k}"] = finger.format(f=f.lower(), k=k, s=sidename[0], side=sidename)
    return out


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
