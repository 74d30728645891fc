"""The bone mapping of an armature object: a thin bpy adaptor over `model_core.rig.mapping`.

Builds a `RigHierarchy` from the armature (bone names parent-first, parents, rest heads and
tails in armature space) and keeps the per-rig settings on the object as custom properties:
`obj["remos_mapping"]` (a JSON string {joint: bone}, "" = deliberately unmapped; overrides win
over the preset) and `obj["remos_preset"]` (optional: force a naming preset, or "structure").
Everything else (presets, side normalization, the structural matcher, required-joint rules,
joint fill-in, descriptions) is the core's.
"""
from __future__ import annotations

import json

import numpy as np
from model_core.rig import mapping as _mapping
from model_core.rig.mapping import (FINGERS, PRESETS, STRUCTURE, JointSpec, MappingError, RigHierarchy,  # noqa: F401
                                    RigMapping, is_tail_joint, joint_description, joint_specs, mapping_status,
                                    split_side)
from model_core.rig.rest import FingerChain
from model_core.skeleton import Skeleton

OVERRIDE_KEY = "remos_mapping"
PRESET_KEY = "remos_preset"  # optional: force a naming preset instead of auto-detection
PANEL_FIX = ("map them in the ReMoS panel's bone mapping list (or rename the bones to a "
             "supported convention) and try again")


def _check_armature(obj) -> None:
    if obj is None:
        raise MappingError("no armature given: pick an armature object in the ReMoS panel")
    if getattr(obj, "type", None) != "ARMATURE":
        raise MappingError(f"object {obj.name!r} is a {obj.type.lower()}, not an armature: "
                           "pick an armature in the ReMoS panel")


def bone_names_parent_first(obj) -> tuple[str, ...]:
    """The armature's bone names ordered so every parent precedes its children."""
    out, seen = [], set()

    def visit(bone):
        out.append(bone.name)
        seen.add(bone.name)
        for child in bone.children:
            visit(child)

    for bone in obj.data.bones:
        if bone.parent is None and bone.name not in seen:
            visit(bone)
    return tuple(out)


def rig_hierarchy(obj) -> RigHierarchy:
    """The armature's bones as a RigHierarchy (rest heads/tails in armature space, deform flags)."""
    _check_armature(obj)
    names = bone_names_parent_first(obj)
    bones = obj.data.bones
    index = {n: i for i, n in enumerate(names)}
    parents = tuple(index[bones[n].parent.name] if bones[n].parent else -1 for n in names)
    heads = np.array([bones[n].head_local for n in names], dtype=np.float64).reshape(-1, 3)
    tails = np.array([bones[n].tail_local for n in names], dtype=np.float64).reshape(-1, 3)
    return RigHierarchy(names, parents, heads, tails, tuple(bones[n].use_deform for n in names))


def detect_preset(obj) -> tuple[str, int]:
    """The naming preset matching most of the rig's bones, and how many landmarks it found."""
    return _mapping.detect_preset(rig_hierarchy(obj))


# ---- custom properties on the armature object ----------------------------------------------
def get_overrides(obj) -> dict[str, str]:
    """The per-rig overrides stored on the armature object ({joint: bone or ""})."""
    raw = obj.get(OVERRIDE_KEY) if obj is not None else None
    if raw is None:
        return {}
    if isinstance(raw, str):
        try:
            data = json.loads(raw) if raw.strip() else {}
        except json.JSONDecodeError as exc:
            raise MappingError(f"armature {obj.name!r}: custom property {OVERRIDE_KEY!r} is not "
                               f"valid JSON ({exc}); clear the overrides in the ReMoS panel") from None
    elif hasattr(raw, "to_dict"):  # an ID property group
        data = raw.to_dict()
    else:  # a number, a list, ...: not something this add-on wrote
        data = None
    if not isinstance(data, dict):
        raise MappingError(f"armature {obj.name!r}: {OVERRIDE_KEY!r} must map joint names to "
                           "bone names; clear the overrides in the ReMoS panel")
    return {str(k): str(v) for k, v in data.items()}


def set_override(obj, joint: str, bone_or_empty: str | None) -> None:
    """Map `joint` to a bone by hand ("" = leave unmapped, None = back to the preset)."""
    _check_armature(obj)
    if bone_or_empty and bone_or_empty not in obj.data.bones:
        raise MappingError(f"armature {obj.name!r} has no bone {bone_or_empty!r} to map "
                           f"joint {joint!r} to")
    data = get_overrides(obj)
    if bone_or_empty is None:
        data.pop(joint, None)
    else:
        data[joint] = bone_or_empty
    obj[OVERRIDE_KEY] = json.dumps(data, sort_keys=True)


def clear_overrides(obj) -> None:
    """Remove every mapping override from the armature object."""
    if obj is not None and OVERRIDE_KEY in obj:
        del obj[OVERRIDE_KEY]


def forced_preset(obj) -> str:
    """The preset forced by the object's custom property, or "auto"."""
    forced = obj.get(PRESET_KEY)
    if not forced:
        return "auto"
    if forced not in PRESETS and forced != STRUCTURE:
        raise MappingError(f"armature {obj.name!r}: custom property {PRESET_KEY!r} names "
                           f"unknown preset {forced!r}; use one of {sorted(PRESETS) + [STRUCTURE]}")
    return str(forced)


# ---- the mapping --------------------------------------------------------------------------
def resolve_mapping(obj, skeleton: Skeleton) -> RigMapping:
    """The mapping of `skeleton`'s joints onto `obj`: detected preset plus stored overrides."""
    _check_armature(obj)
    return _mapping.resolve_mapping(rig_hierarchy(obj), skeleton, preset=forced_preset(obj),
                                    overrides=get_overrides(obj))


def require_complete(mapping: RigMapping, obj) -> None:
    """Raise MappingError naming the armature and its unmapped required joints, if any."""
    label = f"armature {obj.name!r}" if hasattr(obj, "name") else str(obj)
    _mapping.require_complete(mapping, label, PANEL_FIX)


# ---- fingers ------------------------------------------------------------------------------
def finger_bone_names(obj, mapping: RigMapping | None = None) -> dict[tuple[str, str], list[str]]:
    """{(side "left"/"right", finger): bone names base->tip} found on the rig."""
    return _mapping.finger_bone_names(rig_hierarchy(obj), mapping)


def bones_parent(obj, bone_name: str) -> str | None:
    """Name of a bone's parent, or None."""
    parent = obj.data.bones[bone_name].parent
    return parent.name if parent is not None else None


def finger_chains(obj, mapping: RigMapping | None = None) -> list:
    """The rig's finger chains as `model_core.rig.rest.FingerChain` (indices in parent-first order)."""

    order = {n: i for i, n in enumerate(bone_names_parent_first(obj))}
    return [FingerChain(side=side, finger=finger, bones=tuple(order[b] for b in chain))
            for (side, finger), chain in finger_bone_names(obj, mapping).items()]
