"""The mapping review list (scene.remos.mapping_rows): filled from the rig mapping of the listed rig."""
from __future__ import annotations

from . import model_bridge, rig_mapping

_filling = False  # set while the list is filled, so the rows' update callbacks do not become overrides


def filling() -> bool:
    """Whether fill_mapping_rows is writing the rows right now."""
    return _filling


def fill_mapping_rows(context) -> None:
    """Refresh the mapping review list for the rig mapping_target names."""
    global _filling
    settings = context.scene.remos
    obj = settings.reactor if settings.mapping_target == "REACTOR" else settings.actor
    _filling = True
    try:
        settings.mapping_rows.clear()
        if obj is None or obj.type != "ARMATURE":
            settings.mapping_message = "Pick an armature first"
            return
        skel = model_bridge.model_skeleton(settings.checkpoint)
        try:
            mapping = rig_mapping.resolve_mapping(obj, skel)
        except rig_mapping.MappingError as exc:
            settings.mapping_message = str(exc)
            return
        specs = rig_mapping.joint_specs(skel)
        for joint in skel.joint_names:
            row = settings.mapping_rows.add()
            row.joint = joint
            row.bone = mapping.joint_to_bone.get(joint, "")
            row.required = specs[joint].required
            row.missing = not row.bone
            row.tail = joint in mapping.tail_joints
            row.description = rig_mapping.joint_description(skel, joint)
        settings.mapping_message = rig_mapping.mapping_status(mapping, skel)
    finally:
        _filling = False
