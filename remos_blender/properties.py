"""scene.remos: the ReMoS settings, pins, the mapping review list and the last run's results."""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, PointerProperty, StringProperty)
from bpy.types import PropertyGroup

from model_core.config import CleanupConfig, SamplerConfig
from model_core.settings import QUALITIES as CORE_QUALITIES
from model_core.settings import GenerationSettings

from . import mapping_list


def _is_armature(_self, obj) -> bool:
    return obj.type == "ARMATURE"


def _rig_changed(role: str):
    def update(self, context) -> None:
        obj = getattr(self, role)
        if obj is None or obj.type != "ARMATURE":
            setattr(self, f"{role}_preset", "")
            return
        from . import rig_mapping
        try:
            name, score = rig_mapping.detect_preset(obj)
        except rig_mapping.MappingError:
            return
        setattr(self, f"{role}_preset", f"{name} ({score} landmarks)")
        if self.mapping_target == role.upper():
            mapping_list.fill_mapping_rows(context)
    return update


class REMOS_PG_pin(PropertyGroup):
    """One pinned reactor bone."""

    bone: StringProperty(name="Bone", description="Reactor pose bone kept where its animation puts it")


def _mapping_row_changed(self, context) -> None:
    if mapping_list.filling():
        return
    settings = context.scene.remos
    obj = settings.reactor if settings.mapping_target == "REACTOR" else settings.actor
    if obj is None:
        return
    from . import rig_mapping
    try:
        rig_mapping.set_override(obj, self.joint, self.bone)
    except rig_mapping.MappingError as exc:
        settings.mapping_message = str(exc)
        return
    self.missing = not self.bone


class REMOS_PG_mapping_row(PropertyGroup):
    """A model joint and the rig bone it reads from / writes to."""

    joint: StringProperty(name="Joint", description="Model joint")
    bone: StringProperty(name="Bone", description="Rig bone mapped to this model joint (override)",
                         update=_mapping_row_changed)
    required: BoolProperty(name="Required", description="Generation needs this joint mapped")
    missing: BoolProperty(name="Missing", description="No bone is mapped to this joint")
    tail: BoolProperty(name="Tail", description="The joint is the bone's tail (an end site)")
    description: StringProperty(name="Description", description="What the model joint is")


def _list_rig(context) -> None:
    mapping_list.fill_mapping_rows(context)


_SAMPLER_NAMES = {"dpmpp2m": "DPM-Solver++", "ddim": "DDIM", "ddpm": "DDPM"}
QUALITIES = [(name.upper(), name.title(), f"{_SAMPLER_NAMES.get(method, method)} with {steps} denoising steps")
             for name, (method, steps) in CORE_QUALITIES.items()]   # model_core.settings.QUALITIES
FRAME_RANGES = [
    ("ACTOR", "Actor's animation", "The frames the actor's action keys (or its NLA strips) span"),
    ("SCENE", "Scene range", "The scene's start to end frame"),
    ("CUSTOM", "Custom", "The Start and End frames below"),
]
LONG_CLIPS = [
    ("MODEL", "Model's", "How the model's checkpoint samples clips longer than its window"),
    ("FUSED", "Fused windows", "All windows denoised together and cross-faded at every step"),
    ("CONTINUE", "Continued windows", "Windows one after another, each continuing the clip so far "
                                      "(no creep where windows overlap; the joins keep the velocity)"),
]
DEVICES = [
    ("AUTO", "Auto", "CUDA when available, then MPS, else CPU"),
    ("CPU", "CPU", "Run on the CPU"),
    ("CUDA", "CUDA", "Run on an NVIDIA GPU"),
    ("MPS", "MPS", "Run on Apple silicon"),
]
OTHER_FILE = "FILE"   # the model list's last item: a checkpoint file of the user's own


def _model_items(_self, _context):
    from . import model_bridge
    items = [(str(p), model_bridge.checkpoint_label(p), f"{model_bridge.checkpoint_summary(p)} ({p})", i)
             for i, p in enumerate(model_bridge.installed_checkpoints())]
    items.append((OTHER_FILE, "Other file...", "A ReMoS checkpoint (.pt) of your own, chosen below", len(items)))
    _model_items.cache = items   # Blender needs the strings kept alive
    return items


def _get_model(self) -> int:
    """The model list shows what `checkpoint` holds: '' is the first installed model, an installed
    file its item, any other file (or Other file chosen) the Other file item."""
    items = _model_items(self, None)
    if not self.use_model_file:
        if not self.checkpoint:
            return 0
        for identifier, _name, _desc, number in items[:-1]:
            if identifier == self.checkpoint:
                return number
    return items[-1][3]


def _set_model(self, value: int) -> None:
    items = _model_items(self, None)
    identifier = next((i for i, _n, _d, number in items if number == value), OTHER_FILE)
    self.use_model_file = identifier == OTHER_FILE
    if identifier != OTHER_FILE:
        self.checkpoint = identifier


# Advanced settings the user has not touched keep the model's stored value (or the quality's
# steps): model_bridge passes one only where `is_property_set` says it was set.
class REMOS_PG_settings(PropertyGroup):
    """Everything the ReMoS panel edits."""

    actor: PointerProperty(name="Actor", type=bpy.types.Object, poll=_is_armature,
                           update=_rig_changed("actor"),
                           description="Armature whose motion drives the reaction")
    reactor: PointerProperty(name="Reactor", type=bpy.types.Object, poll=_is_armature,
                             update=_rig_changed("reactor"),
                             description="Armature that receives the generated reaction")
    model: EnumProperty(name="Model", items=_model_items, get=_get_model, set=_set_model,
                        description="The installed model (checkpoint) to generate with, or a file of your own")
    use_model_file: BoolProperty(name="Other model file", default=False,
                                 description="The model is the file below, not an installed one")
    checkpoint: StringProperty(name="Model file", subtype="FILE_PATH",
                               description="ReMoS checkpoint (.pt); empty uses the bundled starter model")
    quality: EnumProperty(name="Quality", items=QUALITIES, default=GenerationSettings.quality.upper(),
                          description="Sampler and denoising steps: Fast, Balanced or Best")
    hand_contact: BoolProperty(name="Hand contact", default=GenerationSettings.hand_contact,
                               description="Meet a hand the actor holds out, and pull the reactor's hand "
                                           "to the actor's where the model says they touch")
    cleanup: BoolProperty(name="Clean up", default=GenerationSettings.clean_up,
                          description="Smooth, keep bone lengths, stand on the actor's floor and plant the "
                                      "feet; off gives the raw model output")
    seed: IntProperty(name="Seed", default=GenerationSettings.seed, min=0, description="Random seed (reuse it to repeat a result)")
    variations: IntProperty(name="Variations", default=GenerationSettings.variations, min=1, max=16,
                            description="Samples generated at once, one action each")
    frame_range: EnumProperty(name="Frames", items=FRAME_RANGES, default="ACTOR",
                              description="Which frames to generate")
    frame_start: IntProperty(name="Start", default=1, description="First frame (custom range)")
    frame_end: IntProperty(name="End", default=120, description="Last frame (custom range)")

    # ---- Advanced (a closed sub-panel); untouched, each is the model's own (or the quality's)
    device: EnumProperty(name="Device", items=DEVICES, default="AUTO")
    reaction_from_model: BoolProperty(name="Model's reaction strength", default=True,
                                      description="Use the reaction strengths stored with the model (the starter's "
                                                  "body 0.5, measured closest to real reactions, and hands 1); off: "
                                                  "the value below, for the whole reaction")
    reaction_strength: FloatProperty(name="Reaction strength", default=SamplerConfig.reaction_strength, min=0.0, soft_max=3.0, max=10.0,
                                     description="How strongly the reaction follows the actor (classifier-free "
                                                 "guidance; 1 = plain, more = follows the actor more, less = more "
                                                 "like the model's single-person motion; any value but 1 runs the "
                                                 "network twice per step; models without a 'no actor' input ignore it)")
    guidance: FloatProperty(name="Guidance", default=SamplerConfig.guidance, min=0.0, soft_max=0.1, precision=4,
                            description="Spatial guidance strength pulling hands into contact "
                                        "(untouched: the model's)")
    contact_guidance: FloatProperty(name="Contact guidance", default=SamplerConfig.contact_guidance, min=0.0, max=1.0,
                                    description="Share of the gap to the actor's nearest hand closed per "
                                                "denoising step where the hands interact (untouched: the model's)")
    contact_threshold: FloatProperty(name="Contact threshold", default=SamplerConfig.contact_threshold, min=0.01, soft_max=1.0,
                                     unit="LENGTH",
                                     description="Wrist-to-partner distance below which guidance acts "
                                                 "(untouched: the model's)")
    key_falloff: IntProperty(name="Key falloff", default=SamplerConfig.constraint_falloff, min=0, max=60,
                             description="Model frames over which pins and keys ease in and out "
                                         "(untouched: the model's)")
    relocation_speed: FloatProperty(name="Relocation speed", default=SamplerConfig.relocation_speed, min=0.0, soft_max=3.0, precision=2,
                                    description="m/s: the slowest pace at which the reactor walks over to where "
                                                "the model's windows put it (untouched: the model's)")
    long_clips: EnumProperty(name="Long clips", items=LONG_CLIPS, default="MODEL",
                             description="Clips longer than the model's window (0.8 s for the starter)")
    plan_steps: BoolProperty(name="Plan steps", default=CleanupConfig.steps,
                             description="Clean up: where the body travels the feet take planned steps "
                                         "(one planted, one swinging); off locks only the model's own "
                                         "foot contacts, so a gliding model glides (untouched: the model's)")
    steps: IntProperty(name="Denoising steps", default=CORE_QUALITIES[GenerationSettings.quality][1], min=1, max=1000,
                       description="Denoising steps per stage (untouched: the quality's; DDPM runs every step)")

    pins: CollectionProperty(type=REMOS_PG_pin)
    pins_index: IntProperty()
    mapping_rows: CollectionProperty(type=REMOS_PG_mapping_row)
    mapping_index: IntProperty()
    mapping_target: EnumProperty(name="Rig", items=[("ACTOR", "Actor", ""), ("REACTOR", "Reactor", "")],
                                 default="ACTOR", description="Whose bone mapping the list shows",
                                 update=lambda self, context: _list_rig(context))
    actor_preset: StringProperty(name="Actor preset")
    reactor_preset: StringProperty(name="Reactor preset")
    mapping_message: StringProperty(name="Mapping")

    running: BoolProperty(name="Running", options={"SKIP_SAVE"})
    progress: FloatProperty(name="Progress", subtype="FACTOR", min=0.0, max=1.0, options={"SKIP_SAVE"})
    status: StringProperty(name="Status")
    last_seed: IntProperty(name="Last seed", default=-1)
    last_seconds: FloatProperty(name="Last time", unit="TIME_ABSOLUTE")
    last_actions: StringProperty(name="Last actions")


CLASSES = (REMOS_PG_pin, REMOS_PG_mapping_row, REMOS_PG_settings)


def register() -> None:
    """Register the property groups and scene.remos."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.remos = PointerProperty(type=REMOS_PG_settings)


def unregister() -> None:
    """Remove scene.remos and the property groups."""
    del bpy.types.Scene.remos
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
