"""Blender version quirks of actions in one place (4.2 LTS .. 5.0).

4.4 introduced slotted actions (Action -> slots; Action -> layers -> strips -> channelbag per
slot -> F-curves); 5.0 removed the legacy `Action.fcurves`. Everything else in the add-on
gets F-curves, creates and assigns actions only through these helpers.
Operators that need a different context must use `context.temp_override(...)`, never
context dictionaries (removed in 4.0).
"""
from __future__ import annotations

import re

import bpy
import numpy as np

SLOTTED = bpy.app.version >= (4, 4, 0)

_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def _first_object_slot(action):
    from bpy_extras import anim_utils
    helper = getattr(anim_utils, "action_get_first_suitable_slot", None)
    if helper is not None:
        return helper(action, "OBJECT")
    return next((s for s in action.slots if s.target_id_type in {"OBJECT", "UNSPECIFIED"}), None)


def _slot_for(action, obj, create: bool = False):
    """The slot of `action` that animates `obj` (assigned slot, then by name, then first fit)."""
    ad = obj.animation_data
    if ad is not None and ad.action == action and ad.action_slot is not None:
        return ad.action_slot
    slot = action.slots.get("OB" + obj.name)
    if slot is None:
        slot = _first_object_slot(action)
    if slot is None and create:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
    return slot


def _channelbag(action, slot, ensure: bool):
    if not ensure:
        from bpy_extras import anim_utils
        helper = getattr(anim_utils, "action_get_channelbag_for_slot", None)
        if helper is not None:
            return helper(action, slot)
        for layer in action.layers:
            for strip in layer.strips:
                bag = strip.channelbag(slot)
                if bag is not None:
                    return bag
        return None
    # `anim_utils.action_ensure_channelbag_for_slot` only exists from 5.0: do what it does.
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def fcurves_for(action: bpy.types.Action, obj: bpy.types.Object, ensure: bool = False):
    """F-curve collection of `action` for `obj`; `()` when it holds none for it and not `ensure`."""
    if not SLOTTED:
        return action.fcurves
    slot = _slot_for(action, obj, create=ensure)
    if slot is None:
        return ()
    bag = _channelbag(action, slot, ensure)
    return bag.fcurves if bag is not None else ()


def new_fcurve(action: bpy.types.Action, obj: bpy.types.Object, data_path: str, index: int,
               group: str):
    """Create an F-curve in `action` for `obj`, in the action group named `group`."""
    if not SLOTTED:
        return action.fcurves.new(data_path, index=index, action_group=group)
    bag = _channelbag(action, _slot_for(action, obj, create=True), ensure=True)
    try:
        return bag.fcurves.new(data_path, index=index, group_name=group)
    except TypeError:  # 4.4 channelbags have no group_name argument
        fc = bag.fcurves.new(data_path, index=index)
        grp = bag.groups.get(group)
        fc.group = grp if grp is not None else bag.groups.new(group)
        return fc


def new_action_for(obj: bpy.types.Object, name: str) -> bpy.types.Action:
    """A new empty action with a slot (4.4+) for `obj`; it is not assigned."""
    action = bpy.data.actions.new(name)
    if SLOTTED:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        _channelbag(action, slot, ensure=True)
    else:
        action.id_root = "OBJECT"
    return action


def assign_action(obj: bpy.types.Object, action: bpy.types.Action | None) -> None:
    """Make `action` the active action of `obj` (with the slot meant for it on 4.4+)."""
    ad = obj.animation_data or obj.animation_data_create()
    ad.action = action
    if SLOTTED and action is not None:
        slot = action.slots.get("OB" + obj.name)
        if slot is None:
            slot = _first_object_slot(action)
        if slot is not None and ad.action_slot != slot:
            ad.action_slot = slot


def current_action(obj: bpy.types.Object) -> bpy.types.Action | None:
    """The active action of `obj`, or None."""
    ad = obj.animation_data
    return ad.action if ad is not None else None


def fcurve_bone_name(fcurve) -> str | None:
    """The pose bone an F-curve animates, or None for object-level curves."""
    m = _BONE_PATH.match(fcurve.data_path)
    return m.group(1).replace('\\"', '"').replace("\\\\", "\\") if m else None


def action_keyed_frames(action: bpy.types.Action | None, obj: bpy.types.Object,
                        bone_names=None) -> list[int]:
    """Sorted whole frames where `action` has keys for `obj` (only on `bone_names` if given)."""
    if action is None:
        return []
    wanted = set(bone_names) if bone_names is not None else None
    frames: set[int] = set()
    for fc in fcurves_for(action, obj):
        if wanted is not None and fcurve_bone_name(fc) not in wanted:
            continue
        n = len(fc.keyframe_points)
        if n == 0:
            continue
        co = np.empty(2 * n, dtype=np.float64)
        fc.keyframe_points.foreach_get("co", co)
        frames.update(int(f) for f in np.rint(co[0::2]))
    return sorted(frames)
