"""ReMoS operators: generate (modal from the UI, synchronous from scripts), pins, reactor, mapping."""

import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty
from mathutils import Matrix, Vector

from . import mapping_list, model_bridge, torch_env
from .jobs import GenerationJob

# events that keep the viewport navigable while a generation runs; everything else is held
_NAVIGATION = {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE", "MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE",
               "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE", "WINDOW_DEACTIVATE", "NDOF_MOTION"}

_active_job: GenerationJob | None = None


def interactive(context) -> bool:
    """True inside a Blender window (modal run); False from --background or the bpy module."""
    return context.window is not None and not bpy.app.background


def _unexpected(exc: Exception) -> str:
    """One line for an error nobody planned for (the console keeps nothing else)."""
    text = " ".join(str(exc).split())
    return f"unexpected {type(exc).__name__}: {text[:300]}; nothing was baked (please report it)"


def _redraw(context) -> None:
    screen = context.screen
    if screen is None:
        return
    for area in screen.areas:
        if area.type in {"VIEW_3D", "STATUSBAR"}:
            area.tag_redraw()


class _Generate:
    """Shared by Generate reaction and In-between keyed frames."""

    bl_options = {"REGISTER", "UNDO"}
    inbetween = False

    _job: GenerationJob | None = None
    _timer = None

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            return False
        if _active_job is not None:
            cls.poll_message_set("A ReMoS generation is already running (Esc cancels it)")
            return False
        return True

    def _request(self, context) -> model_bridge.Request:
        return model_bridge.Request.from_scene(context.scene, inbetween=self.inbetween)

    def _fail(self, context, message: str):
        context.scene.remos.status = f"Error: {message}"
        self.report({"ERROR"}, message)
        return {"CANCELLED"}

    def _done(self, context, actions, seconds: float, request) -> None:
        s = context.scene.remos
        s.last_seed = request.seed
        s.last_seconds = seconds
        s.last_actions = ", ".join(a.name for a in actions)
        s.progress = 1.0
        s.status = f"Generated {s.last_actions} in {seconds:.1f} s"
        self.report({"INFO"}, s.status)

    def execute(self, context):
        try:
            request = self._request(context)
            actions, seconds = model_bridge.generate(context, request)
        except model_bridge.GenerationError as exc:
            return self._fail(context, str(exc))
        except KeyboardInterrupt:  # Ctrl+C in a script or --background run: one line, not a traceback
            return self._fail(context, "generation interrupted (Ctrl+C); nothing was baked, the scene is unchanged")
        except Exception as exc:  # never a bare traceback: the status line says what broke
            return self._fail(context, _unexpected(exc))
        self._done(context, actions, seconds, request)
        return {"FINISHED"}

    def invoke(self, context, _event):
        if not interactive(context):
            return self.execute(context)
        global _active_job
        try:
            plan = model_bridge.prepare(context, self._request(context))
        except model_bridge.GenerationError as exc:
            return self._fail(context, str(exc))
        except Exception as exc:
            return self._fail(context, _unexpected(exc))
        try:
            self._job = _active_job = GenerationJob(plan).start()
        except ValueError as exc:  # the pipeline refused the inputs
            _active_job = None
            plan.release()
            return self._fail(context, f"sampling cannot start: {exc}")
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        s = context.scene.remos
        s.running, s.progress, s.status = True, 0.0, "Starting"
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if job.cancelled:  # cancelled from outside (a file was loaded)
            self._end(context)
            return {"CANCELLED"}
        if event.type == "ESC":
            job.cancel()
            self._end(context)
            context.scene.remos.status = "Cancelled; the scene is unchanged"
            self.report({"WARNING"}, "ReMoS generation cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":  # (any window timer may tick the job; they are all short)
            return {"PASS_THROUGH"} if event.type in _NAVIGATION else {"RUNNING_MODAL"}
        try:
            done = job.tick()
        except Exception as exc:  # a sampler failure must not leave the modal handler dangling
            job.cancel()
            self._end(context)
            reason = " ".join(str(exc).split()) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            return self._fail(context, f"sampling failed: {reason}")
        s = context.scene.remos
        s.progress = job.fraction
        s.status = job.message()
        context.window_manager.progress_update(int(100 * job.fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(job.message())
        _redraw(context)
        if not done:
            return {"RUNNING_MODAL"}
        self._end(context)
        try:
            actions = job.finish(context)
        except model_bridge.GenerationError as exc:
            return self._fail(context, str(exc))
        except Exception as exc:
            return self._fail(context, _unexpected(exc))
        # the operator's UNDO flag makes Blender push exactly one undo step for this FINISHED
        self._done(context, actions, time.perf_counter() - job.plan.started, job.plan.request)
        return {"FINISHED"}

    def _end(self, context) -> None:
        global _active_job
        _active_job = None
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        context.scene.remos.running = False
        _redraw(context)


class REMOS_OT_generate_reaction(_Generate, bpy.types.Operator):
    """Generate the reactor's motion from the actor's (keeps pins; the previous action is kept)"""

    bl_idname = "remos.generate_reaction"
    bl_label = "Generate Reaction"


class REMOS_OT_inbetween_keyed(_Generate, bpy.types.Operator):
    """Fill the frames between the reactor's keyed poses, driven by the actor, hitting the keys"""

    bl_idname = "remos.inbetween_keyed"
    bl_label = "In-between Keyed Frames"
    inbetween = True


# ---- pins -------------------------------------------------------------------------------------
def _selected_reactor_bones(context, reactor) -> list[str]:
    """Names of the reactor's selected pose bones (PoseBone.select in 5.0, Bone.select before)."""
    picked = getattr(context, "selected_pose_bones", None)
    if picked:
        return [pb.name for pb in picked if pb.id_data == reactor]
    names = []
    for pb in reactor.pose.bones:
        selected = pb.select if hasattr(pb, "select") else pb.bone.select
        if selected:
            names.append(pb.name)
    return names


class _ReactorOperator:
    bl_options = {"REGISTER", "UNDO"}

    def _reactor(self, context):
        reactor = context.scene.remos.reactor
        if reactor is None:
            self.report({"ERROR"}, "no reactor is set: pick the reactor armature (or Create reactor)")
        return reactor


class REMOS_OT_pin_selected(_ReactorOperator, bpy.types.Operator):
    """Pin the reactor's selected pose bones: generation keeps them where the current animation puts them"""

    bl_idname = "remos.pin_selected"
    bl_label = "Pin Selected"

    def execute(self, context):
        reactor = self._reactor(context)
        if reactor is None:
            return {"CANCELLED"}
        names = _selected_reactor_bones(context, reactor)
        if not names:
            self.report({"ERROR"}, f"no bones of the reactor {reactor.name!r} are selected: "
                                   "select pose bones of the reactor, then Pin selected")
            return {"CANCELLED"}
        pins = context.scene.remos.pins
        have = {p.bone for p in pins}
        for name in names:
            if name not in have:
                pins.add().bone = name
        self.report({"INFO"}, f"Pinned {', '.join(names)}")
        return {"FINISHED"}


class REMOS_OT_unpin_selected(_ReactorOperator, bpy.types.Operator):
    """Unpin the reactor's selected pose bones"""

    bl_idname = "remos.unpin_selected"
    bl_label = "Unpin Selected"

    def execute(self, context):
        reactor = self._reactor(context)
        if reactor is None:
            return {"CANCELLED"}
        names = set(_selected_reactor_bones(context, reactor))
        pins = context.scene.remos.pins
        for i in reversed(range(len(pins))):
            if pins[i].bone in names:
                pins.remove(i)
        return {"FINISHED"}


class REMOS_OT_clear_pins(bpy.types.Operator):
    """Remove every pin"""

    bl_idname = "remos.clear_pins"
    bl_label = "Clear Pins"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        context.scene.remos.pins.clear()
        return {"FINISHED"}


# ---- reactor and mapping ----------------------------------------------------------------------
def _rest_heads(obj) -> dict[str, Vector]:
    return {b.name: obj.matrix_world @ b.head_local for b in obj.data.bones}


def _facing(obj) -> Vector:
    """World forward of a rig: from its hips' left-right line when mapped, else the object's -Y."""
    from . import rig_mapping
    try:
        skel = model_bridge.model_skeleton(bpy.context.scene.remos.checkpoint)
        mapping = rig_mapping.resolve_mapping(obj, skel)
        heads = _rest_heads(obj)
        left = heads[mapping.joint_to_bone[skel.left_hip]]
        right = heads[mapping.joint_to_bone[skel.right_hip]]
        forward = (left - right).cross(Vector((0.0, 0.0, 1.0)))
        forward.z = 0.0
        if forward.length > 1e-6:
            return forward.normalized()
    except (rig_mapping.MappingError, KeyError):  # unmapped hips: fall back to the Blender convention
        pass
    forward = obj.matrix_world.to_3x3() @ Vector((0.0, -1.0, 0.0))
    forward.z = 0.0
    return forward.normalized() if forward.length > 1e-6 else Vector((0.0, -1.0, 0.0))


class REMOS_OT_create_reactor(bpy.types.Operator):
    """Duplicate the actor's rig (no animation), facing the actor, in front of it"""

    bl_idname = "remos.create_reactor"
    bl_label = "Create Reactor"
    bl_options = {"REGISTER", "UNDO"}

    distance: FloatProperty(name="Distance", default=1.0, min=0.1, unit="LENGTH",
                            description="How far in front of the actor the reactor stands")

    def execute(self, context):
        settings = context.scene.remos
        actor = settings.actor
        if actor is None or actor.type != "ARMATURE":
            self.report({"ERROR"}, "no actor armature is set: pick the actor first")
            return {"CANCELLED"}
        forward = _facing(actor)
        reactor = actor.copy()
        reactor.data = actor.data.copy()
        reactor.name = f"{actor.name}_reactor"
        reactor.animation_data_clear()
        for collection in actor.users_collection:
            collection.objects.link(reactor)
        for pb in reactor.pose.bones:  # the copy carries the actor's current pose; start at rest
            pb.location = (0.0, 0.0, 0.0)
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.rotation_euler = (0.0, 0.0, 0.0)
            pb.scale = (1.0, 1.0, 1.0)
        # turn 180 degrees about the vertical through the actor's origin, then step forward
        origin = actor.matrix_world.translation.copy()
        turn = (Matrix.Translation(origin) @ Matrix.Rotation(3.141592653589793, 4, "Z")
                @ Matrix.Translation(-origin))
        scale = context.scene.unit_settings.scale_length or 1.0
        reactor.matrix_world = Matrix.Translation(forward * (self.distance / scale)) @ turn @ actor.matrix_world
        settings.reactor = reactor
        self.report({"INFO"}, f"Created reactor {reactor.name}")
        return {"FINISHED"}


class REMOS_OT_detect_mapping(bpy.types.Operator):
    """Detect the bone naming preset of the actor and reactor and list the mapping for review"""

    bl_idname = "remos.detect_mapping"
    bl_label = "Detect Mapping"
    bl_options = {"REGISTER", "UNDO"}

    reset: BoolProperty(name="Reset overrides", default=False,
                        description="Forget manual overrides on the listed rig first")
    target: EnumProperty(name="Rig", items=[("KEEP", "Listed rig", ""), ("ACTOR", "Actor", ""),
                                            ("REACTOR", "Reactor", "")], default="KEEP")

    def execute(self, context):
        from . import rig_mapping
        settings = context.scene.remos
        if self.target != "KEEP":
            settings.mapping_target = self.target
        if settings.actor is None and settings.reactor is None:
            self.report({"ERROR"}, "no actor or reactor is set: pick the armatures first")
            return {"CANCELLED"}
        for obj, attr in ((settings.actor, "actor_preset"), (settings.reactor, "reactor_preset")):
            if obj is not None and obj.type == "ARMATURE":
                name, score = rig_mapping.detect_preset(obj)
                setattr(settings, attr, f"{name} ({score} landmarks)")
        listed = settings.reactor if settings.mapping_target == "REACTOR" else settings.actor
        if self.reset and listed is not None:
            rig_mapping.clear_overrides(listed)
        mapping_list.fill_mapping_rows(context)
        self.report({"INFO"}, settings.mapping_message)
        return {"FINISHED"}


class REMOS_OT_load_checkpoint(bpy.types.Operator):
    """Load the chosen checkpoint now (shows its skeleton, fps and window)"""

    bl_idname = "remos.load_checkpoint"
    bl_label = "Load Checkpoint"

    def execute(self, context):
        ok, _v, _d, reason = torch_env.torch_status()
        if not ok:
            self.report({"ERROR"}, reason)
            return {"CANCELLED"}
        settings = context.scene.remos
        try:
            path = model_bridge.checkpoint_path(settings.checkpoint)
            model_bridge.load_model(path, model_bridge.device_name(settings.device))
        except (model_bridge.GenerationError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{path.name}: {model_bridge.cached_model_info(path)}")
        return {"FINISHED"}


CLASSES = (REMOS_OT_generate_reaction, REMOS_OT_inbetween_keyed, REMOS_OT_pin_selected,
           REMOS_OT_unpin_selected, REMOS_OT_clear_pins, REMOS_OT_create_reactor,
           REMOS_OT_detect_mapping, REMOS_OT_load_checkpoint)


@bpy.app.handlers.persistent
def _cancel_on_load(*_args) -> None:
    """Loading a file drops modal handlers: forget a running job so Generate works again."""
    global _active_job
    if _active_job is not None:
        _active_job.cancel()
        _active_job = None


def register() -> None:
    """Register the operators."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.app.handlers.load_pre.append(_cancel_on_load)


def unregister() -> None:
    """Unregister the operators (a running job is cancelled)."""
    _cancel_on_load()
    for handler in list(bpy.app.handlers.load_pre):  # also a copy left by Reload Scripts
        if getattr(handler, "__name__", "") == "_cancel_on_load" and handler.__module__ == __name__:
            bpy.app.handlers.load_pre.remove(handler)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
