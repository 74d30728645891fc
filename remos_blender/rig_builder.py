"""Armatures built in code: the CMU/BVH-named rig the demo uses (also the tests' base rig).

Laid out like Blender's BVH importer lays out the CMU skeleton: head at the joint, tail at the
mean of the children (end sites where the file has them), metres, Euler rotation modes.
"""
from __future__ import annotations

import bpy
from mathutils import Vector
from model_core.skeleton import CMU_BVH_END_SITES, CMU_BVH_OFFSETS, CMU_UNIT_M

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
