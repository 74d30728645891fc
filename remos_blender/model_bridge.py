"""Scene <-> model arrays: read the actor and the pins/keys, run `model_core.pipeline`, bake the reactor.

Checkpoints are found, loaded once and cached here. Torch is imported lazily (first
generation), never at register time, so the add-on registers in a Blender without PyTorch.
"""
from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import model_core
import numpy as np
from model_core import settings as core_settings
from model_core import skeleton as core_skeleton
from model_core.rig import fit, skeleton_map

from . import torch_env

# model_core's torch-importing modules (pipeline, checkpoint, devices) are imported inside the
# functions that run a generation or read a checkpoint, so the add-on registers without torch.
if TYPE_CHECKING:
    from model_core.pipeline import Constraints, PipelineRun, ReactionPipeline, ReactionRequest
    from model_core.settings import GenerationSettings

    from .rig_mapping import RigMapping


class GenerationError(Exception):
    """Generation cannot run; the message says what to fix."""


# ---- checkpoints ------------------------------------------------------------------------------
def bundled_checkpoint_dir() -> Path:
    """model_core/checkpoints (the starter model shipped with the add-on)."""
    return Path(model_core.__file__).resolve().parent / "checkpoints"


def user_checkpoint_dir(create: bool = False) -> Path | None:
    """The extension's user checkpoint folder; None when not running as an extension."""
    package = __package__ or ""
    if not package.startswith("bl_ext."):
        return None
    import bpy
    return Path(bpy.utils.extension_path_user(package, path="checkpoints", create=create))


def installed_checkpoints() -> list[Path]:
    """Bundled starter checkpoints, then the user's, sorted by name within each folder."""
    found = []
    for folder in (bundled_checkpoint_dir(), user_checkpoint_dir(create=True)):
        if folder is not None and folder.is_dir():
            found += sorted(folder.glob("*.pt"))
    return found


def default_checkpoint() -> Path | None:
    """The first installed checkpoint (the bundled starter when present)."""
    found = installed_checkpoints()
    return found[0] if found else None


_model_cache: dict[tuple, object] = {}


# windows per network call on the CPU: a call on all 19 windows of a 10 s clip held a UI tick for
# 0.6 s; four hold it for about 0.06 s and, each batch's actor encoded once, cost no more in all
CPU_WINDOW_BATCH = 4


def device_name(choice: str) -> str:
    """The torch device ('cpu', 'cuda', 'mps') the panel's AUTO/CPU/CUDA/MPS picks; ValueError if unavailable
    (torch must be importable: check torch_env.torch_status first)."""
    from model_core.devices import resolve_device
    return str(resolve_device(choice))


def checkpoint_path(text: str) -> Path:
    """The checkpoint a settings string names (empty: the default installed one)."""
    if not text:
        default = default_checkpoint()
        if default is None:
            raise GenerationError(
                "no checkpoint is installed: choose a .pt file in the Model box or copy one into "
                f"{bundled_checkpoint_dir()}")
        return default
    import bpy
    return Path(bpy.path.abspath(text)).expanduser()


def load_model(path: Path, device: str = "cpu"):
    """Load a checkpoint once per (path, mtime, size, device); later calls reuse it."""
    if not path.is_file():
        raise GenerationError(f"checkpoint {path} does not exist: pick an installed model or fix the path")
    stat = path.stat()
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size, device)
    model = _model_cache.get(key)
    if model is None:
        from model_core import checkpoint
        try:
            model = checkpoint.load_checkpoint(path, device=device)
        except checkpoint.CheckpointError as exc:
            raise GenerationError(f"checkpoint {path.name} cannot be used: {exc}") from None
        except Exception as exc:  # corrupt zip, truncated file, ...
            raise GenerationError(f"checkpoint {path.name} is damaged or not a ReMoS checkpoint "
                                  f"({type(exc).__name__}: {exc}); pick another one") from None
        for old in [k for k in _model_cache if k[0] == key[0]]:
            del _model_cache[old]
        _model_cache[key] = model
    return model


_summary_cache: dict[tuple, tuple[str, dict]] = {}


def _described(path: Path) -> tuple[str, dict]:
    """(summary line, describe_checkpoint's dict) of a checkpoint file, read once per mtime;
    ('', {}) when unknown, ('unusable: ...', {}) when the file cannot be used."""
    try:
        stat = path.stat()
    except OSError:
        return "", {}
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _summary_cache:
        if not torch_env.torch_status()[0]:
            return "", {}
        from model_core import checkpoint
        try:
            info = checkpoint.describe_checkpoint(path)
            _summary_cache[key] = (f"{info['skeleton']}, {info['fps']:g} fps, window {info['window']}", info)
        except Exception as exc:  # shown instead of the summary: the file is unusable
            _summary_cache[key] = (f"unusable: {str(exc)[:80]}", {})
    return _summary_cache[key]


def checkpoint_summary(path: Path) -> str:
    """'cmu, 30 fps, window 32' for a checkpoint file (read once per mtime); '' when unknown."""
    return _described(path)[0]


def stored_reaction_strength(path: Path) -> str:
    """For the panel: '0.5' (the reaction strength stored with the checkpoint; '0.5, hands 1'
    where the hand stage stores its own), 'not used by this model' (no "no actor" memory, so
    no guidance on the actor), or '' when unknown."""
    info = _described(path)[1]
    if not info:
        return ""
    strength, hands = info.get("reaction_strength"), info.get("hand_reaction_strength")
    if strength is None:
        return "not used by this model"
    return f"{strength:g}" if hands is None or hands == strength else f"{strength:g}, hands {hands:g}"


def cached_model_info(path: Path) -> str:
    """'cmu, 31 joints, 30 fps, window 32' for a checkpoint already loaded, else ''."""
    try:
        resolved = str(path.resolve())
    except OSError:
        return ""
    for key, model in _model_cache.items():
        if key[0] == resolved:
            skel = model.skeleton
            return f"{skel.name}, {skel.num_joints} joints, {model.fps:g} fps, window {model.window}"
    return ""


def model_skeleton(text: str, device: str = "cpu"):
    """The skeleton of the checkpoint a settings string names (cmu preset when torch is absent)."""
    if torch_env.torch_status()[0]:
        try:
            return load_model(checkpoint_path(text), device).skeleton
        except GenerationError:
            pass
    return core_skeleton.preset("cmu")


# ---- one generation ---------------------------------------------------------------------------
# Advanced panel settings -> the GenerationSettings override each one sets, when the user set it
ADVANCED_OVERRIDES = {
    "guidance": "sampler.guidance",
    "contact_guidance": "sampler.contact_guidance",
    "contact_threshold": "sampler.contact_threshold",
    "key_falloff": "sampler.constraint_falloff",
    "relocation_speed": "sampler.relocation_speed",
    "long_clips": "sampler.long_clips",
    "plan_steps": "cleanup.steps",
    "steps": "sampler.steps",
}


def generation_settings(s, threads: int = 0) -> GenerationSettings:
    """The GenerationSettings of scene.remos `s`: its main settings, and the Advanced ones the user set
    (`is_property_set`); untouched ones keep the model's stored value, as the CLI's defaults do."""
    overrides = []
    for prop, key in ADVANCED_OVERRIDES.items():
        if not s.is_property_set(prop):
            continue
        if (prop == "long_clips" and s.long_clips == "MODEL") or (prop == "contact_guidance" and not s.hand_contact) \
                or (prop == "plan_steps" and not s.cleanup):
            continue
        value = getattr(s, prop)
        overrides.append((key, value.lower() if isinstance(value, str) else value))
    return core_settings.GenerationSettings(
        model=s.checkpoint, quality=s.quality.lower(), seed=s.seed, variations=s.variations,
        reaction_strength=None if s.reaction_from_model else s.reaction_strength,
        hand_contact=s.hand_contact, clean_up=s.cleanup, device=s.device.lower(), threads=threads,
        overrides=tuple(overrides))


@dataclass(frozen=True)
class Request:
    """What the user asked for, copied out of scene.remos (so later edits do not race a run)."""

    actor: str
    reactor: str
    settings: GenerationSettings | None = None   # None: GenerationSettings() (the product's defaults)
    frame_range: str = "CUSTOM"          # ACTOR: prepare() sets frame_start/end to the actor's animation
    frame_start: int = 1
    frame_end: int = 60
    pins: tuple[str, ...] = ()
    inbetween: bool = False

    def __post_init__(self) -> None:
        if self.settings is None:
            object.__setattr__(self, "settings", core_settings.GenerationSettings())

    @property
    def seed(self) -> int:
        """The first variation's seed."""
        return self.settings.seed

    @property
    def checkpoint(self) -> str:
        """The checkpoint path as the panel holds it ('' for the default installed model)."""
        return self.settings.model

    @classmethod
    def from_scene(cls, scene, inbetween: bool = False) -> "Request":
        """Copy the settings in scene.remos."""
        s = scene.remos
        f0, f1 = (scene.frame_start, scene.frame_end) if s.frame_range == "SCENE" else (s.frame_start, s.frame_end)
        return cls(actor=s.actor.name if s.actor else "", reactor=s.reactor.name if s.reactor else "",
                   settings=generation_settings(s, _cpu_threads_setting()), frame_range=s.frame_range,
                   frame_start=f0, frame_end=f1, pins=tuple(p.bone for p in s.pins), inbetween=inbetween)


def frame_range(scene) -> tuple[int, int]:
    """The frames scene.remos.frame_range picks (the actor's animation by default)."""
    s = scene.remos
    if s.frame_range == "SCENE":
        return scene.frame_start, scene.frame_end
    if s.frame_range == "CUSTOM" or s.actor is None or s.actor.type != "ARMATURE":
        return s.frame_start, s.frame_end
    return actor_range(s.actor)


def actor_range(actor) -> tuple[int, int]:
    """(first, last) frame of the actor's animation; GenerationError when it has none."""
    from . import scene_io
    found = scene_io.animation_range(actor)
    if found is None:
        raise GenerationError(f"the actor {actor.name!r} has no animation (no keys or NLA strips): key or "
                              "import its motion, or set Frames to Scene range or Custom")
    return found


def _cpu_threads_setting() -> int:
    from . import preferences
    return preferences.cpu_threads()


@dataclass
class Plan:
    """Everything read from the scene and loaded, ready to sample; nothing written yet."""

    request: Request
    pipeline: ReactionPipeline
    inputs: ReactionRequest             # model space at scene frames: actor, pins/keys, reactor rest
    actor_mapping: RigMapping
    reactor_mapping: RigMapping
    threads_before: int | None = None    # torch CPU threads to restore when the run ends
    started: float = field(default_factory=time.perf_counter)
    reactor_uid: int = 0                 # the reactor's session_uid: names can change mid-run

    @property
    def skeleton(self):
        """The model's skeleton."""
        return self.pipeline.skeleton

    @property
    def targets(self) -> Constraints | None:
        """Pins and keys (model space) at the scene frames of the range, or None."""
        return self.inputs.targets

    def release(self) -> None:
        """Give torch its previous CPU thread count back (after finishing or cancelling)."""
        if self.threads_before is not None:   # the count before the first of overlapping runs comes back
            torch_env.restore_cpu_threads(self.threads_before)
            self.threads_before = None

    def start(self) -> PipelineRun:
        """A fresh pipeline run (iterate it to advance; close it to cancel; `.result` is fitted)."""
        return self.pipeline.run(self.inputs)


def _armature(name: str, role: str, ui_name: str):
    import bpy
    if not name:
        raise GenerationError(f"no {role} is set: pick the {role}'s armature in the ReMoS tab "
                              f"({ui_name})")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise GenerationError(f"the {role} {name!r} no longer exists: pick another armature")
    if obj.type != "ARMATURE":
        raise GenerationError(f"the {role} {name!r} is a {obj.type.lower()}, not an armature: "
                              f"pick an armature object")
    return obj


def _object_by_uid(uid: int, name: str, role: str):
    """The object with this session_uid (it survives renames); GenerationError when it is gone."""
    import bpy
    for obj in bpy.data.objects:
        if obj.session_uid == uid:
            return obj
    raise GenerationError(f"the {role} {name!r} was deleted while generating: nothing was baked; "
                          "pick a reactor and generate again")


def _mapping(obj, skeleton, role: str) -> RigMapping:
    from . import rig_mapping
    try:
        mapping = rig_mapping.resolve_mapping(obj, skeleton)
        rig_mapping.require_complete(mapping, obj)
    except rig_mapping.MappingError as exc:
        raise GenerationError(f"{role} {obj.name!r}: {exc}") from None
    return mapping


def _scene_constraints(req: Request, reactor, mapping, skeleton, scene) -> Constraints | None:
    """Pins and keys at the range's scene frames (model space), or None."""
    from . import scene_io
    f0, f1 = req.frame_start, req.frame_end
    n = f1 - f0 + 1
    mask = np.zeros((n, skeleton.num_joints), dtype=bool)
    positions = np.zeros((n, skeleton.num_joints, 3), dtype=np.float64)
    if req.pins:
        missing = [b for b in req.pins if b not in reactor.pose.bones]
        if missing:
            raise GenerationError(f"pinned bones {missing} are not bones of the reactor "
                                  f"{reactor.name!r}: click Clear pins and pin again")
        pin_mask, pin_pos = scene_io.read_pins(reactor, mapping, skeleton, list(req.pins), f0, f1)
        pin_mask = np.asarray(pin_mask, dtype=bool)
        if not pin_mask.any():
            raise GenerationError(f"none of the pinned bones {list(req.pins)} is mapped to a "
                                  "model joint: map them in the Bone mapping list or pin other bones")
        positions[pin_mask] = np.asarray(pin_pos)[pin_mask]
        mask |= pin_mask
    if req.inbetween:
        frames, key_mask, key_pos = scene_io.keyed_frame_constraints(reactor, mapping, skeleton, f0, f1)
        key_mask = np.asarray(key_mask, dtype=bool)
        if len(frames) == 0 or not key_mask.any():
            raise GenerationError(f"the reactor {reactor.name!r} has no keyed frames in {f0}-{f1}: "
                                  "key a few reactor poses first (or use Generate reaction)")
        positions[key_mask] = np.asarray(key_pos)[key_mask]
        mask |= key_mask
    if not mask.any():
        return None
    from model_core.pipeline import Constraints
    return Constraints(mask, scene_io.to_model_space(positions, scene))


def _rest_joints(context, obj, mapping, skeleton, frame: int) -> np.ndarray:
    """(J, 3) model-space joints of a rig in its rest pose (for its segment lengths)."""
    from . import scene_io
    arm = obj.data
    old = arm.pose_position
    arm.pose_position = "REST"
    try:
        rest = scene_io.read_joint_tracks(context, obj, mapping, skeleton, frame, frame)[0]
    finally:
        arm.pose_position = old
    return scene_io.to_model_space(rest, context.scene)


def _actor_model_joints(context, actor, mapping, skeleton, f0: int, f1: int) -> np.ndarray:
    """(F, J, 3) model-space actor joints. An actor rig that lacks the model's finger joints but
    maps completely onto another preset with a skeleton map (a CMU rig for a remocap model) is
    read as that preset and mapped, as the CLI does (model_core.rig.skeleton_map)."""
    from . import rig_mapping, scene_io
    scene = context.scene
    specs, hands = rig_mapping.joint_specs(skeleton), set(skeleton.hand_names)
    if any(j in hands and not specs[j].coincident for j in mapping.missing_optional):
        for name in core_skeleton.PRESETS:
            source = core_skeleton.preset(name)
            if name == skeleton.name or not skeleton_map.can_map(source, skeleton):
                continue
            other = rig_mapping.resolve_mapping(actor, source)
            if not other.missing_required and not other.missing_optional:
                tracks = scene_io.read_joint_tracks(context, actor, other, source, f0, f1)
                return skeleton_map.map_positions(scene_io.to_model_space(np.asarray(tracks, dtype=np.float64), scene),
                                          source, skeleton)
    tracks = scene_io.read_joint_tracks(context, actor, mapping, skeleton, f0, f1)
    return scene_io.to_model_space(np.asarray(tracks, dtype=np.float64), scene)


def prepare(context, request: Request) -> Plan:
    """Validate the request, load the model and read the scene; raises GenerationError."""
    actor = _armature(request.actor, "actor", "Actor")
    reactor = _armature(request.reactor, "reactor", "Reactor, or click Create reactor")
    if actor == reactor:
        raise GenerationError("actor and reactor are the same armature: pick two different rigs "
                              "(Create reactor makes one)")
    ok, _v, _d, reason = torch_env.torch_status()
    if not ok:
        raise GenerationError(reason)
    if request.frame_range == "ACTOR":
        first, last = actor_range(actor)
        request = dataclasses.replace(request, frame_range="CUSTOM", frame_start=first, frame_end=last)
    f0, f1 = request.frame_start, request.frame_end
    if f1 < f0:
        raise GenerationError(f"the frame range {f0}-{f1} is empty: set End to at least Start")
    try:
        device = device_name(request.settings.device)
    except ValueError as exc:
        raise GenerationError(str(exc)) from None
    model = load_model(checkpoint_path(request.checkpoint), device)
    skeleton = model.skeleton
    actor_mapping = _mapping(actor, skeleton, "actor")
    reactor_mapping = _mapping(reactor, skeleton, "reactor")

    from . import rig_mapping, scene_io
    scene = context.scene
    frame, subframe = scene.frame_current, scene.frame_subframe
    try:
        actor_world = _actor_model_joints(context, actor, actor_mapping, skeleton, f0, f1)
        scene_constraints = _scene_constraints(request, reactor, reactor_mapping, skeleton, scene)
        reactor_rest = _rest_joints(context, reactor, reactor_mapping, skeleton, f0)
    except (rig_mapping.MappingError, ValueError) as exc:
        raise GenerationError(str(exc)) from None
    finally:
        scene.frame_set(frame, subframe=subframe)
    from model_core import pipeline as pipeline_mod
    inputs = pipeline_mod.ReactionRequest(actor_world, scene_io.scene_fps(scene), scene_constraints, reactor_rest,
                                          first_frame=f0, frame_label="scene frame")
    try:
        settings = dataclasses.replace(request.settings, device=device)
        batch = None
        if device == "cpu":   # one network call per UI tick stays short; the batch changes no result
            # a reaction strength other than 1 runs the network twice per call: half the windows
            strength = core_settings.build_configs(settings, model).sampler.reaction_strength
            batch = CPU_WINDOW_BATCH if strength == 1.0 else max(1, CPU_WINDOW_BATCH // 2)
        pipeline = core_settings.make_pipeline(model, settings, window_batch=batch)
        pipeline.check(inputs)
    except pipeline_mod.HeightError as exc:
        rig = actor if exc.role == "actor" else reactor
        raise GenerationError(f"{exc.role} {rig.name!r}: {exc}. Re-import it at the right scale (BVH in "
                              "centimetres: Scale 0.01) or scale the armature object") from None
    except pipeline_mod.PipelineError as exc:  # bad inputs, a limit, steps past the schedule
        raise GenerationError(str(exc)) from None
    except ValueError as exc:  # ConfigError (an out-of-range setting), a bad overlap/device
        raise GenerationError(f"sampler settings: {exc}") from None
    threads = None
    if device == "cpu":  # fewer threads than cores keeps each step (and each UI tick) short
        threads = torch_env.set_cpu_threads(request.settings.threads)
    return Plan(request=request, pipeline=pipeline, inputs=inputs, actor_mapping=actor_mapping,
                reactor_mapping=reactor_mapping, threads_before=threads, reactor_uid=reactor.session_uid)


def action_name(seed: int, variation: int) -> str:
    """ReMoS_seed42: variation k of a run with seed s is the sample of seed s + k."""
    return f"ReMoS_seed{seed + variation}"


def finish(context, plan: Plan, result: np.ndarray) -> list:
    """Bake each variation (the pipeline's fitted (K, F, J, 3) joints) as a new action on the reactor,
    assign the first; returns the actions."""
    import bpy
    from . import bake
    reactor = _object_by_uid(plan.reactor_uid, plan.request.reactor, "reactor")
    result = np.asarray(result)
    if result.ndim == 3:
        result = result[None]
    previous = reactor.animation_data.action if reactor.animation_data else None
    previous_slot = getattr(reactor.animation_data, "action_slot", None) if previous else None
    previous_fake = previous.use_fake_user if previous is not None else None
    created = []
    try:
        for k in range(result.shape[0]):
            name = action_name(plan.request.seed, k)
            action = _bake(context, reactor, plan, result[k], name)
            created.append(action)   # from here on a failure removes it
            if plan.targets is not None:
                created[-1] = _refine_constraints(context, reactor, plan, action, name, created)
            created[-1].use_fake_user = True   # unassigned variations must survive save/reload
        _restore_assignment(reactor, previous, previous_slot)
        bake.assign_result(reactor, created[0], keep_previous=True)
    except BaseException as exc:   # an error, or Ctrl+C: nothing of this run stays in the file
        _restore_assignment(reactor, previous, previous_slot)
        if previous is not None and previous_fake is not None and previous.use_fake_user != previous_fake:
            previous.use_fake_user = previous_fake
        for action in created:
            if action is not None:   # every entry is alive: a removed one is set to None first
                bpy.data.actions.remove(action)
        if isinstance(exc, (ValueError, KeyError)):  # MappingError is a ValueError
            raise GenerationError(f"baking onto {reactor.name!r} failed: {exc}") from exc
        raise
    return created


def _bake(context, reactor, plan: Plan, joints_model: np.ndarray, name: str):
    from . import bake, scene_io
    joints = scene_io.from_model_space(joints_model, context.scene)
    return bake.bake_reaction(reactor, joints, plan.reactor_mapping, plan.skeleton,
                              plan.request.frame_start, name)


def _baked_joints(context, reactor, plan: Plan, action) -> np.ndarray:
    """(F, J, 3) model-space joints of the reactor as `action` animates it."""
    from . import anim_compat, scene_io
    anim_compat.assign_action(reactor, action)
    f0, f1 = plan.request.frame_start, plan.request.frame_end
    world = scene_io.read_joint_tracks(context, reactor, plan.reactor_mapping, plan.skeleton, f0, f1)
    return scene_io.to_model_space(world, context.scene)


PIN_TOLERANCE_M = 5e-4


def _refine_constraints(context, reactor, plan: Plan, action, name: str, created: list | None = None,
                        rounds: int = 3):
    """Re-bake until pinned/keyed joints land on target as the rig really evaluates them
    (`model_core.rig.fit.refit_constrained` decides what to change). `created[-1]` always holds the
    action that stands now (None between removing one and baking its replacement), so a failure
    part-way leaves the caller exactly the action to remove."""
    import bpy
    refit = fit.refit_constrained   # looked up per call: a test replaces it
    mask, targets = plan.targets.mask, plan.targets.positions
    created = created if created is not None else [action]
    for _ in range(rounds):
        baked = _baked_joints(context, reactor, plan, action)
        if np.linalg.norm(baked[mask] - targets[mask], axis=-1).max() < PIN_TOLERANCE_M:
            break
        joints = refit(baked, plan.inputs.rest, plan.skeleton, (mask, targets))
        created[-1] = None
        bpy.data.actions.remove(action)  # frees the name for its replacement
        action = _bake(context, reactor, plan, joints, name)
        created[-1] = action
    return action


def _restore_assignment(obj, action, slot) -> None:
    from . import anim_compat
    ad = obj.animation_data
    if action is None:
        if ad is not None:
            ad.action = None
        return
    if ad is None or ad.action != action:
        anim_compat.assign_action(obj, action)
    if slot is not None and getattr(obj.animation_data, "action_slot", None) != slot:
        try:
            obj.animation_data.action_slot = slot
        except (RuntimeError, TypeError):  # the old slot no longer suits the action: keep Blender's pick
            pass


def generate(context, request: Request) -> tuple[list, float]:
    """Synchronous generation (scripts, --background): returns (actions, seconds)."""
    plan = prepare(context, request)
    try:
        result = plan.start().run_to_end()
    except ValueError as exc:  # the pipeline's input checks (prepare ran them already)
        raise GenerationError(f"sampling cannot run: {exc}") from None
    finally:
        plan.release()
    actions = finish(context, plan, result)
    return actions, time.perf_counter() - plan.started


def checkpoint_label(path: Path) -> str:
    """File name plus its folder kind for the model list."""
    user = user_checkpoint_dir()
    kind = "user" if user is not None and path.parent == user else "bundled"
    return f"{path.stem} ({kind})" if os.path.exists(path) else path.stem
