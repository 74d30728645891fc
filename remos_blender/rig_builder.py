"""Armatures built in code: the CMU/BVH-named rig the demo uses (also the tests' base rig).

Laid out like Blender's BVH importer lays out the CMU skeleton: head at the joint, tail at the
mean of the children (end sites where the file has them), metres, Euler rotation modes.
"""
from __future__ import annotations

import bpy
from mathutils import Vector

from ._core import core_module

CMU_UNIT_M = core_module("motion.bvh").CMU_UNIT_M

# CMU BVH offsets (the 18_01 file's hierarchy), Y-up, facing +Z, in CMU units.
CMU_BVH_OFFSETS = {
    "Hips": (None, (0, 0, 0)), "LHipJoint": ("Hips", (0, 0, 0)),
    "LeftUpLeg": ("LHipJoint", (1.37959, -1.78713, 0.86582)),
    "LeftLeg": ("LeftUpLeg", (2.54611, -6.99539, 0)),
    "LeftFoot": ("LeftLeg", (2.59951, -7.14211, 0)),
    "LeftToeBase": ("LeftFoot", (0.18493, -0.50810, 1.96120)),
    "RHipJoint": ("Hips", (0, 0, 0)),
    "RightUpLeg": ("RHipJoint", (-1.33564, -1.78713, 0.86582)),
    "RightLeg": ("RightUpLeg", (-2.52705, -6.94302, 0)),
    "RightFoot": ("RightLeg", (-2.55964, -7.03257, 0)),
    "RightToeBase": ("RightFoot", (-0.25804, -0.70896, 2.12109)),
    "LowerBack": ("Hips", (0, 0, 0)), "Spine": ("LowerBack", (-0.02031, 2.24248, -0.18900)),
    "Spine1": ("Spine", (0.08342, 2.24689, -0.03799)), "Neck": ("Spine1", (0, 0, 0)),
    "Neck1": ("Neck", (-0.11607, 1.55844, 0.24628)), "Head": ("Neck1", (0.06877, 1.60174, -0.17013)),
    "LeftShoulder": ("Spine1", (0, 0, 0)), "LeftArm": ("LeftShoulder", (3.47537, 0.55866, -0.72348)),
    "LeftForeArm": ("LeftArm", (5.38154, 0, 0)), "LeftHand": ("LeftForeArm", (3.33312, 0, 0)),
    "LeftFingerBase": ("LeftHand", (0, 0, 0)), "LeftHandIndex1": ("LeftFingerBase", (0.71079, 0, 0)),
    "LThumb": ("LeftHand", (0, 0, 0)),
    "RightShoulder": ("Spine1", (0, 0, 0)), "RightArm": ("RightShoulder", (-3.27844, 0.90739, -0.35708)),
    "RightForeArm": ("RightArm", (-5.16954, 0, 0)), "RightHand": ("RightForeArm", (-3.38287, 0, 0)),
    "RightFingerBase": ("RightHand", (0, 0, 0)),
    "RightHandIndex1": ("RightFingerBase", (-0.81797, 0, 0)), "RThumb": ("RightHand", (0, 0, 0)),
}
CMU_BVH_END_SITES = {
    "LeftToeBase": (0, 0, 1.02054), "RightToeBase": (0, 0, 1.11821), "Head": (0.03358, 1.61266, -0.08543),
    "LeftHandIndex1": (0.57306, 0, 0), "LThumb": (0.58181, 0, 0.58181),
    "RightHandIndex1": (-0.65947, 0, 0), "RThumb": (-0.66953, 0, 0.66953),
}


def yup_to_zup_vector(v) -> Vector:
    return Vector((v[0], -v[2], v[1]))


def new_armature(name: str, location=(0.0, 0.0, 0.0)) -> bpy.types.Object:
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    bpy.context.view_layer.update()
    return obj


def build_bones(obj, bones: list[tuple[str, str | None, Vector, Vector, float]]) -> None:
    """Create edit bones (name, parent, head, tail, roll) in order; connect where heads touch."""
    view_layer = bpy.context.view_layer
    view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    eb = obj.data.edit_bones
    for name, parent, head, tail, roll in bones:
        b = eb.new(name)
        b.head, b.tail, b.roll = head, tail, roll
        if parent is not None:
            b.parent = eb[parent]
            b.use_connect = (eb[parent].tail - b.head).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")


def build_cmu_rig(name: str = "CMU", location=(0.0, 0.0, 0.0), unit: float = CMU_UNIT_M
                  ) -> bpy.types.Object:
    """An armature laid out like a Blender BVH import of the CMU skeleton (metres, Euler)."""
    obj = new_armature(name, location)
    heads: dict[str, Vector] = {}
    for joint, (parent, off) in CMU_BVH_OFFSETS.items():
        heads[joint] = (heads[parent] if parent else Vector((0, 0, 1.0))) + yup_to_zup_vector(off) * unit
    children: dict[str, list[str]] = {}
    for joint, (parent, _) in CMU_BVH_OFFSETS.items():
        if parent:
            children.setdefault(parent, []).append(joint)
    bones = []
    for joint, (parent, _) in CMU_BVH_OFFSETS.items():
        if joint in CMU_BVH_END_SITES:
            tail = heads[joint] + yup_to_zup_vector(CMU_BVH_END_SITES[joint]) * unit
        else:
            tail = sum((heads[c] for c in children[joint]), Vector()) / len(children[joint])
        if (tail - heads[joint]).length < 1e-4:  # what the importer does with zero lengths
            tail = heads[joint] + Vector((0, 0, 0.1 * unit * 10))
        bones.append((joint, parent, heads[joint], tail, 0.0))
    build_bones(obj, bones)
    for pb in obj.pose.bones:
        pb.rotation_mode = "ZXY"
    return obj
