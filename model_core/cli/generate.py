"""Headless generation: `python -m model_core generate --actor actor.bvh --out reactor.bvh`.

The settings are the add-on's, with the panel's words and the same defaults (quality Fast,
the model's own reaction strength, hand contact and clean up on): the flags and `--set` build one
`model_core.settings.GenerationSettings`, and `settings.make_pipeline` turns it into the
`ReactionPipeline` the add-on runs. The CLI takes the whole clip.

Inputs (--actor, --reactor-from) are BVH files or .npz files:
- BVH: Y-up (the BVH convention), any unit. `--bvh-scale` is metres per file unit; by default
  it is told from the skeleton's height (metres, centimetres, millimetres, inches, CMU units
  (CMU_UNIT_M, 0.0564 m)) and printed; files that key every joint's translation (6 channels
  per joint) collapse in their rest pose, so their skeleton is taken from the first frame.
  A body height outside 0.5-2.6 m is refused (wrong units): pass --bvh-scale.
- .npz: `positions` (F, J, 3) metres Y-up, `fps`, `skeleton` (JSON of Skeleton.describe()).
A BVH's joints are mapped onto the model's skeleton by `model_core.rig.mapping` (as the add-on
maps an armature): `--mapping auto` takes the best naming preset and lets the structural
matcher find what the names do not (so `b00..b30` hierarchies work), `--mapping PRESET` forces a
preset, `--mapping FILE.json` ({"model joint": "file joint"}) overrides joints by hand. Joints the
file lacks (CMU LHipJoint, LowerBack, Neck1, fingers) are filled in. .npz files name the
skeleton's joints directly. The clip is resampled to the model's fps, sampled, resampled back
to the actor's fps and frame count, and fitted.

Outputs:
- .bvh: the actor file's hierarchy and channel layout (its joint names, OFFSETs, channels): the
  reactor is fitted to its bone lengths (the root height scaled so the feet meet the floor; pins
  and keys met) and retargeted with the add-on's bake solver (`model_core.rig.retarget`), so
  Blender, Maya or MotionBuilder import it. With --variations K > 1: `<name>_1.bvh`..`<name>_K.bvh`.
- .npz: `positions` (K, F, J, 3) float32 metres Y-up in the skeleton's joint order (the model's
  own proportions), `fps`, `skeleton` (JSON), `seed` (variation k used seed + k).
Pins: the --pin joints follow their positions in --reactor-from on every frame. Keyframes: the
--keyframes frames (0-based, the actor file's numbering) take all joints from --reactor-from.
The sampler meets both at the model's frames (a key at the nearest one); the written positions
are then set to the targets on every actor frame.
Progress goes to stderr, written paths to stdout. Bad input exits with code 2 and a one-line
message saying what to fix, before sampling starts; an output that is an input (same path or
same file through a link) is refused, and outputs are written beside their targets and renamed
into place only when all are complete.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..limits import DEFAULT_LIMITS, InputError, Limits, check_finite_positions, check_fps
from ..motion.bvh import CMU_UNIT_M, BvhError, BvhMotion, BvhSkeleton, format_bvh, forward_kinematics, read_bvh
from ..motion.resample import sample_at
from ..rig.bvh_rig import bvh_hierarchy, bvh_rig, has_position_channels, motion_from_retarget, rest_heads, rest_offsets
from ..rig.mapping import (PRESETS, MappingError, RigMapping, joints_from_bones, load_mapping_file, require_complete,
                          resolve_mapping)
from ..rig.retarget import bone_joint_array, retarget
from ..safe_io import atomic_outputs, check_output_location, open_npz, refuse_overwriting_inputs
from ..settings import DEVICES, QUALITIES, GenerationSettings
from ..skeleton import PRESETS as SKELETON_PRESETS
from ..skeleton import Skeleton, preset

# Standing heights (file units) -> metres per unit, for BVH files that do not say.
_HEIGHT_UNITS = ((0.8, 2.5, 1.0, "metres"), (10.0, 40.0, CMU_UNIT_M, "CMU units"),
                 (40.0, 80.0, 0.0254, "inches"), (80.0, 250.0, 0.01, "centimetres"),
                 (800.0, 2500.0, 0.001, "millimetres"))
_CMU_NAMES = {"LHipJoint", "RHipJoint", "LowerBack", "Neck1"}


class GenerateError(InputError):
    """The command cannot run as asked; the message says what to fix."""


@dataclass(frozen=True)
class Clip:
    """One input file: its joint names and world positions (F, J_file, 3) metres Y-up, fps, and for
    BVH files the hierarchy and the mapping of the model's joints onto it."""

    path: Path
    names: tuple[str, ...]
    positions: np.ndarray
    fps: float
    template: BvhSkeleton | None = None
    scale: float = 1.0
    frame_time: float | None = None
    offsets: np.ndarray | None = None   # the template's real rest offsets (file units)
    mapping: RigMapping | None = None   # BVH: model joint -> file joint
    units: str = ""                     # BVH: why `scale` was chosen, when it was guessed

    @property
    def frames(self) -> int:
        """Number of frames."""
        return int(self.positions.shape[0])

    def pick(self, skeleton: Skeleton, names: list[str] | None = None, role: str = "") -> np.ndarray:
        """(F, len(names), 3) positions of skeleton joints (all joints by default): through the
        mapping for a BVH (joints the file lacks filled in), by name for an .npz."""
        names = list(skeleton.joint_names) if names is None else names
        if self.mapping is not None:
            index = {n: i for i, n in enumerate(self.names)}
            joints = joints_from_bones(self.positions, None, index, self.mapping, skeleton)
            return joints[:, skeleton.indices(names)]
        lookup = {n: i for i, n in enumerate(self.names)}
        picks, missing = [], []
        for name in names:
            j = skeleton.index(name)
            parent = skeleton.joint_names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else None
            if name in lookup:
                picks.append(lookup[name])
            elif parent is not None and name == f"{parent}Wrist" and parent in lookup:
                picks.append(lookup[parent])  # remocap's duplicate wrist slot
            else:
                missing.append(name)
        if missing:
            raise GenerateError(f"{self.path} lacks joints that the {skeleton.name!r} skeleton{role} needs: "
                                f"{missing}; rename them in the file or use a checkpoint trained for its skeleton")
        return self.positions[:, picks]


MAPPING_FIX = ("pass --mapping PRESET (one of {presets}) or --mapping FILE.json holding "
               '{{"model joint": "file joint", ...}}')


def map_bvh(motion: BvhMotion, scale: float, skeleton: Skeleton, spec: str, label: str) -> RigMapping:
    """The mapping of the model's joints onto a BVH file's joints (`spec`: auto, a preset, a .json)."""
    rig = bvh_hierarchy(motion, scale)
    fix = MAPPING_FIX.format(presets=", ".join(["auto", *sorted(PRESETS)]))
    try:
        if spec.lower().endswith(".json"):
            mapping = resolve_mapping(rig, skeleton, "auto", load_mapping_file(spec, skeleton, rig))
        else:
            mapping = resolve_mapping(rig, skeleton, spec)
        require_complete(mapping, label, how_to_fix=fix)
    except MappingError as exc:
        raise GenerateError(f"--mapping {spec}: {exc}") from None
    return mapping


# ---- reading -------------------------------------------------------------------------------------
def guess_bvh_scale(motion: BvhMotion) -> tuple[float, str]:
    """(metres per unit, why) for a BVH that does not state its units.

    The height is the real rest pose's: joints that key their translation (position channels)
    take it from the first frame, since their all-zero rest pose collapses to a point."""
    rest = rest_heads(motion.skeleton, rest_offsets(motion))
    height = float(rest[:, 1].max() - rest[:, 1].min())
    where = "first frame's" if has_position_channels(motion.skeleton) else "rest pose"
    for low, high, scale, unit in _HEIGHT_UNITS:
        if low <= height < high:
            return scale, f"{where} skeleton {height:.3g} units tall, read as {unit}"
    if _CMU_NAMES <= set(motion.skeleton.names):  # the pipeline then says how tall that makes it
        return CMU_UNIT_M, f"CMU joint names ({where} skeleton {height:.3g} units tall)"
    raise GenerateError(f"cannot tell the units of the BVH (its {where} skeleton is {height:.3g} units tall); "
                        "pass --bvh-scale METRES_PER_UNIT (0.01 for centimetres, 0.0564 for CMU)")


def read_clip(path: Path, bvh_scale: float | None, what: str, limits: Limits = DEFAULT_LIMITS,
              skeleton: Skeleton | None = None, mapping: str = "auto", report: bool = True) -> Clip:
    """Read an actor/reactor file (.bvh or .npz); scale None means guess it for a BVH. With a
    skeleton, a BVH's joints are mapped onto it (`mapping`: auto, a preset name or a .json file).
    `report` prints its unit and mapping lines (`report_clip`)."""
    path = Path(path)
    if not path.is_file():
        raise GenerateError(f"{what} file {path} does not exist; check the path")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        try:
            motion = read_bvh(path)
        except BvhError as exc:
            raise GenerateError(f"{what} file is not a readable BVH: {exc}") from None
        if motion.num_frames == 0:
            raise GenerateError(f"{what} file {path} has no frames of motion")
        limits.check_duration(motion.num_frames, motion.fps, f"{what} file {path}")  # before FK allocates
        scale, units = bvh_scale, ""
        if scale is None:
            scale, units = guess_bvh_scale(motion)
        rig_mapping = None
        if skeleton is not None:
            rig_mapping = map_bvh(motion, scale, skeleton, mapping, f"{what} file {path.name}")
        clip = Clip(path, motion.skeleton.names, forward_kinematics(motion, scale), motion.fps,
                    motion.skeleton, scale, motion.frame_time, rest_offsets(motion), rig_mapping, units)
        if report:
            report_clip(clip)
        return clip
    if suffix == ".npz":
        clip = _read_npz(path, what)
        limits.check_duration(clip.frames, clip.fps, f"{what} file {path}")
        return clip
    raise GenerateError(f"{what} file {path} must be a .bvh or .npz file")


def report_clip(clip: Clip, read_as: Skeleton | None = None, model: Skeleton | None = None) -> None:
    """The status lines of a file as it is used: its units (when guessed) and its joint mapping."""
    if clip.units:
        info(f"{clip.path.name}: {clip.scale:g} m per BVH unit ({clip.units}); pass --bvh-scale to override")
    if clip.mapping is not None:
        filled = sorted(clip.mapping.filled)
        onto = (f", read as {read_as.name!r} joints and mapped onto the model's {model.name!r} skeleton"
                if read_as is not None and model is not None and read_as is not model else "")
        info(f"{clip.path.name}: joints mapped by {clip.mapping.preset!r}{onto}"
             + (f"; placed from their neighbours: {', '.join(filled)}" if filled else ""))


def _read_npz(path: Path, what: str) -> Clip:
    try:
        with open_npz(path, what) as data:
            missing = [k for k in ("positions", "fps", "skeleton") if k not in data]
            if missing:
                raise GenerateError(f"{what} file {path} lacks {missing}; it needs positions (F, J, 3) "
                                    "metres Y-up, fps and skeleton (JSON of Skeleton.describe())")
            positions = np.asarray(data["positions"], dtype=np.float64)
            fps = data["fps"].item() if data["fps"].size == 1 else data["fps"]
            desc = json.loads(str(data["skeleton"]))
    except InputError:
        raise
    except Exception as exc:  # not a zip, bad JSON, object arrays
        raise GenerateError(f"{what} file {path} is not a readable .npz clip: {type(exc).__name__}: {exc}") from None
    names = tuple(desc.get("joint_names", ())) if isinstance(desc, dict) else ()
    if positions.ndim == 4 and positions.shape[0] == 1:
        positions = positions[0]  # a one-variation output of this command
    if positions.ndim != 3 or positions.shape[1:] != (len(names), 3):
        raise GenerateError(f"{what} file {path}: positions must be (frames, {len(names)}, 3) for its "
                            f"skeleton's {len(names)} joints; got {positions.shape}")
    fps = check_fps(fps, f"{what} file {path}:")
    if positions.shape[0] == 0:
        raise GenerateError(f"{what} file {path} has no frames (positions is {positions.shape})")
    check_finite_positions(positions, names, f"{what} file {path}", 0, "file frame")
    parents = tuple(desc.get("parents", ()))
    return Clip(path, names, positions, fps, _template_from(names, parents, positions[0]))


def _template_from(names: tuple[str, ...], parents: tuple[int, ...], pose: np.ndarray) -> BvhSkeleton | None:
    """A BVH hierarchy (metres, ZYX) whose rest pose is `pose`; leaves get an End Site."""
    if len(parents) != len(names) or any(not (p == -1 and j == 0) and not 0 <= p < j for j, p in enumerate(parents)):
        return None
    out_names, out_parents, offsets, channels, ends = [], [], [], [], []
    rot = ("Zrotation", "Yrotation", "Xrotation")
    has_kids = {p for p in parents if p >= 0}
    index = {}
    for j, (name, p) in enumerate(zip(names, parents)):
        leaf_end = j not in has_kids and p >= 0 and name == f"{names[p]}End"
        index[j] = len(out_names)
        out_names.append(name)
        out_parents.append(index[p] if p >= 0 else -1)
        offsets.append(pose[j] - pose[p] if p >= 0 else np.zeros(3))
        channels.append(() if leaf_end else (("Xposition", "Yposition", "Zposition") + rot if p < 0 else rot))
        ends.append(leaf_end)
        if j not in has_kids and not leaf_end:  # a named leaf joint keeps its name and gets an end site
            out_names.append(f"{name}End")
            out_parents.append(index[j])
            bone = pose[j] - pose[p] if p >= 0 else np.array([0.0, 0.1, 0.0])
            offsets.append(0.25 * bone)
            channels.append(())
            ends.append(True)
    return BvhSkeleton(tuple(out_names), tuple(out_parents), np.array(offsets), tuple(channels), tuple(ends))


# ---- constraints ---------------------------------------------------------------------------------
def _names(text: str, skeleton: Skeleton, flag: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in skeleton.joint_names]
    if not names or unknown:
        raise GenerateError(f"{flag}: unknown joint names {unknown or [text]}; the {skeleton.name!r} "
                            f"skeleton's joints are {list(skeleton.joint_names)}")
    return names


def _frames(text: str, frames: int) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise GenerateError(f"--keyframes {text!r}: give comma-separated whole frame numbers, e.g. 10,40") from None
    bad = [v for v in values if not 0 <= v < frames]
    if not values or bad:
        raise GenerateError(f"--keyframes: bad frame numbers {bad or [text]}; the actor file has {frames} "
                            f"frames, numbered 0 to {frames - 1}")
    return values


def _at_times(clip: Clip, seconds: np.ndarray, picked: np.ndarray, flag: str, need: float) -> np.ndarray:
    """`picked` (F, J, 3) of `clip` sampled at the given times; the clip must last `need` seconds."""
    last = (clip.frames - 1) / clip.fps
    if last + 0.5 / clip.fps < need:
        raise GenerateError(f"{flag} {clip.path} covers {last:.3f} s ({clip.frames} frames at {clip.fps:g} fps) "
                            f"but the constraints need {need:.3f} s; give a file as long as the actor's")
    return sample_at(picked, seconds * clip.fps)


def build_constraints(args: argparse.Namespace, skeleton: Skeleton, actor: Clip, scale: float | None,
                      limits: Limits = DEFAULT_LIMITS):
    """Pins (--pin) and keyframes (--keyframes) from --reactor-from at the actor's frames (sampler
    Constraints), or None."""
    from ..sampler import Constraints

    if (args.pin or args.keyframes) and not args.reactor_from:
        raise GenerateError("--pin and --keyframes take the reactor's positions from a file: add "
                            "--reactor-from FILE (.bvh or .npz)")
    if args.reactor_from and not (args.pin or args.keyframes):
        raise GenerateError("--reactor-from is read for --pin JOINTS or --keyframes FRAMES: name the joints to "
                            "pin or the frames to key")
    if not args.reactor_from:
        return None
    J = skeleton.num_joints
    mask, positions = np.zeros((actor.frames, J), dtype=bool), np.zeros((actor.frames, J, 3))
    clip_times = np.arange(actor.frames) / actor.fps
    pins = _names(args.pin, skeleton, "--pin") if args.pin else []
    frames = _frames(args.keyframes, actor.frames) if args.keyframes else []
    source = read_clip(args.reactor_from, scale, "--reactor-from", limits, skeleton, args.mapping)
    if pins:
        joints = skeleton.indices(pins)
        mask[:, joints] = True
        positions[:, joints] = _at_times(source, clip_times, source.pick(skeleton, pins, " (pins)"),
                                         "--reactor-from", clip_times[-1])
    if frames:
        seconds = clip_times[frames]
        mask[frames] = True
        positions[frames] = _at_times(source, seconds, source.pick(skeleton, None, " (keyframes)"),
                                      "--reactor-from", float(seconds.max()))
    return Constraints(mask, positions)


# ---- writing -------------------------------------------------------------------------------------
def output_paths(out: Path, variations: int) -> list[Path]:
    """The files a run writes: `out`, or `<name>_1..K` for K > 1 BVH variations."""
    out = Path(out)
    if out.suffix.lower() == ".npz" or variations == 1:
        return [out]
    return [out.with_name(f"{out.stem}_{k + 1}{out.suffix}") for k in range(variations)]


def write_result(out: Path, results: np.ndarray, actor: Clip, skeleton: Skeleton, seed: int) -> list[Path]:
    """Write (K, F, J, 3) reactor positions as .npz or BVH (one per variation); returns the paths.

    Every file goes to a temporary file beside its target; all are renamed into place only when
    all are complete, so a failure leaves earlier files as they were."""
    out = Path(out)
    paths = output_paths(out, len(results))
    if out.suffix.lower() == ".npz":
        with atomic_outputs(paths) as (handle,):
            np.savez(handle, positions=results.astype(np.float32), fps=np.float64(actor.fps),
                     skeleton=json.dumps(skeleton.describe()), seed=np.int64(seed))
        return paths
    _check_bvh_output(actor)
    rig = bvh_rig(actor.template, actor.scale, actor.offsets)
    mapping = actor.mapping or _name_mapping(actor.template, skeleton)
    bones = set(rig.rest.bone_names)  # end sites are no bones: the joints on them are aim targets only
    on_bones = dataclasses.replace(mapping, joint_to_bone={j: b for j, b in mapping.joint_to_bone.items()
                                                            if b in bones})
    bone_joint = bone_joint_array(rig.rest, on_bones, skeleton)
    fingers = rig.finger_chains(mapping.finger_bones)
    frame_time = actor.frame_time or 1.0 / actor.fps
    with atomic_outputs(paths) as handles:
        for positions, handle in zip(results, handles):
            # BVH file axes are the model's (Y-up), in metres once scaled: the joints go in as they are
            pose = retarget(rig.rest, bone_joint, positions, skeleton, fingers, up=(0.0, 1.0, 0.0))
            handle.write(format_bvh(motion_from_retarget(rig, pose, frame_time)).encode("utf-8"))
    return paths


def _name_mapping(template: BvhSkeleton, skeleton: Skeleton) -> RigMapping:
    """The identity mapping of a hierarchy made from the skeleton's own joints (an .npz actor)."""
    names = set(template.names)
    return RigMapping(joint_to_bone={n: n for n in skeleton.joint_names if n in names}, tail_joints=set(),
                      preset="names", missing_required=[], missing_optional=[])


# ---- progress ------------------------------------------------------------------------------------
def info(message: str) -> None:
    """One status line on stderr."""
    print(message, file=sys.stderr, flush=True)


class ProgressLine:
    """A tqdm-style line on stderr (stage, window, step/total, bar, rate, ETA); no tqdm needed."""

    def __init__(self, stream=None, width: int = 24):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width, self.started, self.last_tenth = width, time.perf_counter(), -1

    def update(self, progress) -> None:
        """Show one Progress (rewritten in place on a terminal, every 10 % otherwise)."""
        step, total = progress.step, max(progress.total, 1)
        tenth = 10 * step // total
        if not self.tty and tenth == self.last_tenth and step != total:
            return
        self.last_tenth = tenth
        elapsed = max(time.perf_counter() - self.started, 1e-9)
        rate = step / elapsed
        eta = (total - step) / rate if rate > 0 else 0.0
        filled = self.width * step // total
        line = (f"{progress.stage:<4} window {progress.window + 1}/{progress.windows} "
                f"{step}/{total} [{'#' * filled}{'.' * (self.width - filled)}] "
                f"{rate:.1f} step/s ETA {int(eta) // 60}:{int(eta) % 60:02d}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ---- command -------------------------------------------------------------------------------------
SET_HELP = """--set KEY=VALUE (repeatable; later ones win, the flags above win over them) reaches every
setting the panel keeps in Advanced, and the research knobs, with the model's stored value as
the default; values are read as TOML (20, 0.5, true, fused):
  threads=N                  torch CPU threads (0: the physical cores but one)
  sampler.steps=N            denoising steps (the quality's by default); sampler.method=ddim|dpmpp2m|ddpm
  sampler.guidance=G         spatial guidance strength (paper: 1e-3)
  sampler.contact_guidance=S share of the hands' gap closed per step where they touch (0 = off)
  sampler.contact_threshold=M  wrist-to-partner distance (m) below which guidance acts
  sampler.constraint_falloff=N model frames over which pins and keys ease in and out (key falloff)
  sampler.relocation_speed=V   m/s the reactor walks over where the model's windows disagree
  sampler.bound_root_speed=false  the windows' positions cross-faded as they are
  sampler.long_clips=fused|continue   sampler.plant_feet=false (continued windows: the network's own feet)
  cleanup.steps=false        no planned foot steps (lock only the model's own foot contacts); cleanup.*
  limits.max_minutes=M  limits.max_variations=K  limits.max_memory_gb=G (0: 80 % of the free memory)
--set FILE.toml reads a file of the same keys (top level: quality, seed, threads, ...; tables
[sampler], [cleanup], [limits]). A full traceback of an unexpected error: python -m model_core
--debug generate ... (or REMOS_DEBUG=1)."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (`generate: error: ...`), not the usage block."""

    def error(self, message: str):
        """Print `<command>: error: <message>` and exit 2."""
        name = self.prog.split()[-1]
        self.exit(2, f"{name}: error: {message} (see --help)\n")


def _strength(text: str) -> float | str:
    """--reaction-strength: a number, or 'model' for the strengths stored with the model."""
    if text.strip().lower() == "model":
        return "model"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a number nor 'model'") from None


def parser() -> argparse.ArgumentParser:
    """The `generate` arguments: the panel's settings (no defaults of their own), inputs and outputs."""
    p = OneLineParser(prog="python -m model_core generate", description=__doc__.split("\n\n")[0],
                      epilog=SET_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = GenerationSettings()
    p.add_argument("--actor", required=True, type=Path, metavar="FILE", help="actor motion: .bvh or .npz")
    p.add_argument("--out", required=True, type=Path, metavar="FILE", help="reactor output: .bvh or .npz")
    p.add_argument("--model", type=Path, default=None, metavar="FILE",
                   help=f"checkpoint file (default: the bundled starter {d.model_path().name})")
    p.add_argument("--quality", choices=list(QUALITIES), default=None,
                   help="sampler and steps: " + ", ".join(f"{q} = {m} {n}" for q, (m, n) in QUALITIES.items())
                        + f" (default {d.quality})")
    p.add_argument("--seed", type=int, default=None, metavar="N", help=f"random seed (default {d.seed})")
    p.add_argument("--variations", type=int, default=None, metavar="K",
                   help=f"K samples, seeds seed..seed+K-1 (default {d.variations})")
    p.add_argument("--reaction-strength", type=_strength, default=None, metavar="S",
                   help="how strongly the reaction follows the actor, for the whole reaction (1 = plain; default "
                        "'model': the strengths stored with the model)")
    p.add_argument("--no-hand-contact", action="store_true",
                   help="do not pull interacting hands together (the model's contact guidance off)")
    p.add_argument("--no-cleanup", action="store_true",
                   help="skip the cleanup (smoothing, bone lengths, floor, planted feet): the raw model output")
    p.add_argument("--device", choices=list(DEVICES), default=None, help=f"default {d.device}")
    p.add_argument("--pin", default="", metavar="JOINTS",
                   help="comma-separated joints that follow --reactor-from on every frame, e.g. LeftHand,RightHand")
    p.add_argument("--keyframes", default="", metavar="FRAMES",
                   help="comma-separated 0-based actor frames whose pose comes from --reactor-from, e.g. 10,40")
    p.add_argument("--reactor-from", type=Path, default=None, metavar="FILE",
                   help=".bvh/.npz reactor motion the pins and keyframes take their positions from")
    p.add_argument("--mapping", default="auto",
                   help="how BVH joints stand for the model's: auto (the best naming preset, then the structure "
                        f"of the hierarchy), a preset ({', '.join(sorted(PRESETS))}), or FILE.json "
                        '{"model joint": "file joint"} overriding auto')
    p.add_argument("--bvh-scale", type=float, default=None, metavar="M",
                   help="metres per BVH unit (default: told from the skeleton's height)")
    p.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE",
                   help="any other setting (repeatable): see below")
    return p


def settings_from(args: argparse.Namespace) -> GenerationSettings:
    """The GenerationSettings the arguments ask for: the defaults, then --set, then the flags given."""
    settings = GenerationSettings().with_assignments(args.assignments)
    given = {"model": str(args.model) if args.model is not None else None, "quality": args.quality,
             "seed": args.seed, "variations": args.variations, "device": args.device,
             "hand_contact": False if args.no_hand_contact else None,
             "clean_up": False if args.no_cleanup else None}
    if args.reaction_strength is not None:
        given["reaction_strength"] = None if args.reaction_strength == "model" else args.reaction_strength
    return dataclasses.replace(settings, **{k: v for k, v in given.items()
                                            if v is not None or k == "reaction_strength"})


def check_arguments(args: argparse.Namespace, settings: GenerationSettings, limits: Limits) -> None:
    """Every argument that needs no file, and the output location, before anything is read."""
    if args.out.suffix.lower() not in (".bvh", ".npz"):
        raise GenerateError(f"--out {args.out} must end in .bvh or .npz")
    limits.check_variations(settings.variations)
    limits.check_seed(settings.seed, settings.variations)
    if args.bvh_scale is not None and not 0 < args.bvh_scale < float("inf"):
        raise GenerateError(f"--bvh-scale must be a positive number of metres per unit, got {args.bvh_scale}")
    outputs = output_paths(args.out, settings.variations)
    for path in outputs:
        check_output_location(path)
    inputs = {"actor": args.actor, "--reactor-from": args.reactor_from, "--model": settings.model_path()}
    refuse_overwriting_inputs(inputs, outputs)


def _load_model(settings: GenerationSettings):
    from .. import settings as settings_mod
    from ..checkpoint import CheckpointError, load_checkpoint

    path = settings.model_path()
    if not settings.model and not path.is_file():
        raise GenerateError(f"no --model given and the starter model {settings_mod.STARTER} is not present; pass "
                            "--model PATH, or train one with `python -m model_core train --config "
                            "cmu_starter` and copy its .pt there")
    try:
        return load_checkpoint(path, device="cpu")
    except CheckpointError as exc:
        raise GenerateError(str(exc)) from None


def _check_bvh_output(actor: Clip) -> None:
    if actor.template is None:
        raise GenerateError(f"{actor.path}: its skeleton has no valid parent list, so no BVH can be written; "
                            "write .npz instead")


def _read_actor(args: argparse.Namespace, limits: Limits, skeleton: Skeleton) -> tuple[Clip, np.ndarray, Skeleton]:
    """(the actor clip, its joints on the model's skeleton, the skeleton the file is read as).

    The file is read as the model's own skeleton unless it lacks that skeleton's finger joints and
    maps completely onto another preset with a skeleton map onto the model's (a CMU actor for a
    remocap model: its fingers then come from the map's template hand, not from collapsed joints).
    Its unit and mapping lines are printed once, for the reading that is used."""
    from ..rig.skeleton_map import can_map, map_positions

    sources = [preset(n) for n in SKELETON_PRESETS if n != skeleton.name and can_map(preset(n), skeleton)]
    first_error: GenerateError | None = None
    actor = None
    try:
        actor = read_clip(args.actor, args.bvh_scale, "actor", limits, skeleton, args.mapping, report=False)
        if actor.mapping is None or not actor.mapping.missing_optional or not sources:
            report_clip(actor)
            return actor, actor.pick(skeleton), skeleton
    except GenerateError as exc:
        if not sources:
            raise
        first_error = exc
    for source in sources:
        try:
            other = read_clip(args.actor, args.bvh_scale, "actor", limits, source, args.mapping, report=False)
            if other.mapping is not None and other.mapping.missing_optional:
                continue
            joints = other.pick(source)
        except GenerateError:
            continue
        report_clip(other, source, skeleton)
        return other, map_positions(joints, source, skeleton), source
    if first_error is not None:
        raise first_error
    report_clip(actor)
    return actor, actor.pick(skeleton), skeleton


def reaction(args: argparse.Namespace,
             settings: GenerationSettings | None = None) -> tuple[np.ndarray, Clip, Skeleton]:
    """Read the inputs and run the pipeline: ((K, F, J, 3) reactor joints, the actor, the skeleton)."""
    from ..pipeline import HeightError, PipelineError, ReactionRequest
    from ..settings import make_pipeline

    settings = settings or settings_from(args)
    limits = settings.limits()
    check_arguments(args, settings, limits)
    model = _load_model(settings)
    try:   # every setting is checked against the model before a file is read
        pipe = make_pipeline(model, settings)
    except (PipelineError, ValueError) as exc:  # ConfigError, steps past the schedule, unavailable device
        raise GenerateError(str(exc)) from None
    skeleton = model.skeleton
    actor, actor_world, actor_skeleton = _read_actor(args, limits, skeleton)
    to_bvh = args.out.suffix.lower() == ".bvh"
    if to_bvh:
        _check_bvh_output(actor)
    bvh_scale = actor.scale if actor.path.suffix.lower() == ".bvh" else args.bvh_scale
    targets = build_constraints(args, skeleton, actor, bvh_scale, limits)
    try:
        # a BVH keeps the actor file's bones: fit to its lengths (a rigid clip's first frame has them)
        request = ReactionRequest(actor_world, actor.fps, targets, actor_world[0] if to_bvh else None,
                                  first_frame=0, frame_label="file frame")
        job = pipe.run(request)
    except HeightError as exc:
        raise GenerateError(f"{args.actor}: {exc}; pass --bvh-scale METRES_PER_UNIT (0.01 for centimetres, "
                            "0.0254 for inches, 0.001 for millimetres)") from None
    except (PipelineError, ValueError) as exc:  # bad constraints, a limit
        raise GenerateError(str(exc)) from None
    config = pipe.sampler.config
    info(f"actor {actor.path.name}: {actor.frames} frames at {actor.fps:g} fps -> {job.model_frames} frames at "
         f"{model.fps:g} fps; quality {settings.quality} ({config.method} {pipe.sampler.steps_per_stage()} steps), "
         f"{settings.variations} variation(s), seed {settings.seed}, device {pipe.sampler.device}")
    bar = ProgressLine()
    try:
        for progress in job:
            bar.update(progress)
    finally:
        bar.close()
    if to_bvh and actor_skeleton is not skeleton:  # back onto the joints the actor file has
        from ..rig.skeleton_map import map_positions
        return map_positions(job.result, skeleton, actor_skeleton), actor, actor_skeleton
    return job.result, actor, skeleton


def run(args: argparse.Namespace, settings: GenerationSettings | None = None) -> list[Path]:
    """Everything after argument parsing; raises GenerateError for bad input."""
    started = time.perf_counter()
    settings = settings or settings_from(args)
    results, actor, skeleton = reaction(args, settings)
    paths = write_result(args.out, results, actor, skeleton, settings.seed)
    info(f"generated in {time.perf_counter() - started:.1f} s")
    return paths


def _error(exc: Exception) -> int:
    print(f"generate: error: {' '.join(str(exc).split())}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """`python -m model_core generate ...`; returns the exit code (2 for bad input)."""
    try:
        args = parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, its one line already printed)
        return int(exc.code or 0)
    from ..threads import set_threads
    try:
        settings = settings_from(args)
        threads_before = set_threads(settings.threads)
    except (ValueError, InputError) as exc:  # ConfigError: a bad --set
        return _error(exc)
    try:
        paths = run(args, settings)
    except (InputError, BvhError, ConfigError) as exc:  # GenerateError is an InputError
        return _error(exc)
    finally:
        set_threads(threads_before)  # an in-process caller keeps its own thread count
    for path in paths:
        print(path)
    return 0
