"""The ReMoS tab in the 3D View sidebar."""
from __future__ import annotations

import bpy
from bpy.types import Panel, UIList

from . import model_bridge, torch_env
from .preferences import wrap


class _Tab:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ReMoS"


class REMOS_UL_mapping(UIList):
    """Model joint -> rig bone, editable (an edit is stored as an override on the rig)."""

    def draw_item(self, context, layout, _data, item, _icon, _active_data, _active_prop, _index=0,
                  _flt_flag=0):
        s = context.scene.remos
        obj = s.reactor if s.mapping_target == "REACTOR" else s.actor
        row = layout.row(align=True)
        icon = "ERROR" if item.missing and item.required else ("DOT" if item.missing else "BONE_DATA")
        row.label(text=item.joint + (" (tail)" if item.tail else ""), icon=icon)
        row.label(text=item.description)
        if obj is not None and obj.type == "ARMATURE":
            row.prop_search(item, "bone", obj.data, "bones", text="")
        else:
            row.prop(item, "bone", text="")

    def filter_items(self, _context, data, propname):
        rows = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(rows)
        if self.filter_name:
            needle = self.filter_name.lower()
            flags = [self.bitflag_filter_item if needle in (r.joint + r.bone + r.description).lower() else 0
                     for r in rows]
        return flags, []


class REMOS_UL_pins(UIList):
    """Pinned reactor bones."""

    def draw_item(self, _context, layout, _data, item, _icon, _a, _b, _index=0, _flt_flag=0):
        layout.label(text=item.bone, icon="PINNED")


MAIN_SETTINGS = ("actor", "reactor", "model", "quality", "hand_contact", "cleanup", "seed", "variations",
                 "frame_range")
# the closed Advanced sub-panel, in its order; untouched, each keeps the model's (or the quality's) value
ADVANCED_SETTINGS = ("device", "reaction_from_model", "reaction_strength", "guidance", "contact_guidance",
                     "contact_threshold", "key_falloff", "relocation_speed", "long_clips", "plan_steps", "steps")


def visible_settings(s) -> list[str]:
    """The settings the main panel lays out for scene.remos `s`, in order (its draw() iterates this)."""
    names = list(MAIN_SETTINGS)
    if s.model == "FILE":
        names.insert(names.index("model") + 1, "checkpoint")
    if s.frame_range == "CUSTOM":
        names += ["frame_start", "frame_end"]
    return names


class REMOS_PT_main(_Tab, Panel):
    """Actor, reactor, the main settings and generation."""

    bl_label = "ReMoS"
    bl_idname = "REMOS_PT_main"

    def draw(self, context):
        s = context.scene.remos
        layout = self.layout
        col = layout.column(align=True)
        col.use_property_split = True
        for name in visible_settings(s):
            row = col.row()
            if name in ("frame_start", "frame_end"):
                row = col.row(align=True)
            row.prop(s, name)
            if name == "reactor":
                col.operator("remos.create_reactor", icon="ARMATURE_DATA")
                col.separator()
        if s.frame_range != "CUSTOM":
            try:
                f0, f1 = model_bridge.frame_range(context.scene)
                col.label(text=f"Frames {f0}-{f1}")
            except model_bridge.GenerationError as exc:
                col.label(text=str(exc).split(":")[0], icon="ERROR")

        ok, _v, _d, reason = torch_env.torch_status()
        col = layout.column()
        col.enabled = ok and not s.running
        col.scale_y = 1.4
        col.operator("remos.generate_reaction", icon="PLAY")
        sub = layout.column()
        sub.enabled = ok and not s.running
        sub.operator("remos.inbetween_keyed", icon="KEYFRAME")
        if not ok:
            box = layout.box()
            box.label(text="Generate needs PyTorch:", icon="ERROR")
            for line in wrap(reason.split(";")[0], 42):
                box.label(text=line)
            box.label(text="Preferences > Add-ons > ReMoS > Install PyTorch")
        if s.running:
            layout.progress(factor=s.progress, text=s.status or "Generating")
            layout.label(text="Esc cancels", icon="CANCEL")
        elif s.status:
            layout.label(text=s.status)
        if s.last_seed >= 0:
            row = layout.row()
            row.label(text=f"Last seed {s.last_seed}")
            row.label(text=f"{s.last_seconds:.1f} s")


class REMOS_PT_mapping(_Tab, Panel):
    """Detected presets and the per-joint bone list."""

    bl_label = "Bone Mapping"
    bl_parent_id = "REMOS_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.remos
        layout = self.layout
        col = layout.column(align=True)
        col.label(text=f"Actor: {s.actor_preset or 'not detected yet'}")
        col.label(text=f"Reactor: {s.reactor_preset or 'not detected yet'}")
        row = layout.row(align=True)
        row.prop(s, "mapping_target", expand=True)
        row = layout.row(align=True)
        row.operator("remos.detect_mapping", icon="VIEWZOOM")
        row.operator("remos.detect_mapping", text="Reset", icon="LOOP_BACK").reset = True
        if s.mapping_message:
            layout.label(text=s.mapping_message,
                         icon="ERROR" if s.mapping_message.startswith("Missing") else "INFO")
        layout.template_list("REMOS_UL_mapping", "", s, "mapping_rows", s, "mapping_index", rows=6)


class REMOS_OT_use_model_values(bpy.types.Operator):
    """Forget the Advanced settings you changed: the model's stored values (and the quality's steps) again"""

    bl_idname = "remos.use_model_values"
    bl_label = "Use model's values"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.scene.remos
        for name in ADVANCED_SETTINGS:
            s.property_unset(name)
        return {"FINISHED"}


class REMOS_PT_advanced(_Tab, Panel):
    """Device, reaction strength and the sampler and cleanup knobs; untouched ones are the model's."""

    bl_label = "Advanced"
    bl_parent_id = "REMOS_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.remos
        layout = self.layout
        layout.use_property_split = True
        try:
            path = model_bridge.checkpoint_path(s.checkpoint)
            info = (model_bridge.cached_model_info(path) or model_bridge.checkpoint_summary(path)
                    or ("file not found" if not path.exists() else ""))
            stored = model_bridge.stored_reaction_strength(path)
        except model_bridge.GenerationError as exc:
            info, stored = str(exc), ""
        row = layout.row()
        row.label(text=info or "model not loaded yet")
        row.operator("remos.load_checkpoint", text="", icon="FILE_REFRESH")
        layout.prop(s, "device")
        layout.prop(s, "reaction_from_model",
                    text="Model's reaction strength" + (f" ({stored})" if stored else ""))
        strength = layout.row()
        strength.enabled = not s.reaction_from_model
        strength.prop(s, "reaction_strength")
        layout.label(text="Greyed: the model's own value (the quality's steps)")
        for name in ADVANCED_SETTINGS[3:]:
            row = layout.row()
            row.active = s.is_property_set(name) and not (name == "long_clips" and s.long_clips == "MODEL")
            row.enabled = not ((name == "contact_guidance" and not s.hand_contact)
                               or (name == "plan_steps" and not s.cleanup))
            row.prop(s, name)
        layout.operator("remos.use_model_values", icon="LOOP_BACK")


class REMOS_PT_pins(_Tab, Panel):
    """Pinned reactor bones."""

    bl_label = "Pins"
    bl_parent_id = "REMOS_PT_main"

    def draw(self, context):
        s = context.scene.remos
        layout = self.layout
        row = layout.row(align=True)
        row.operator("remos.pin_selected", icon="PINNED")
        row.operator("remos.unpin_selected", icon="UNPINNED")
        row.operator("remos.clear_pins", text="", icon="X")
        if s.pins:
            layout.template_list("REMOS_UL_pins", "", s, "pins", s, "pins_index", rows=3)
        else:
            layout.label(text="No pins: select reactor pose bones and Pin selected")


CLASSES = (REMOS_UL_mapping, REMOS_UL_pins, REMOS_OT_use_model_values, REMOS_PT_main, REMOS_PT_mapping,
           REMOS_PT_pins, REMOS_PT_advanced)


def register() -> None:
    """Register the sidebar panels and lists."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    """Unregister the sidebar panels and lists."""
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
