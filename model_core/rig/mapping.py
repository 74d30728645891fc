"""Which rig bone stands for each model joint: naming presets, the structural matcher,
overrides, the required-joint rules and the fill-in of joints a rig lacks. Pure numpy.

The add-on (`remos_blender/rig_mapping.py`) builds a `RigHierarchy` from an armature; the CLI
builds one from a BVH hierarchy (`rig_from_bvh`). `resolve_mapping(rig, skeleton)` then says,
per model joint, which bone's head (or tail, for end sites) it reads from and writes to.
"""
from __future__ import annotations

import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..skeleton import CMU_REST_OFFSETS_M, Skeleton
from .hierarchy import RigHierarchy
from .joints import (SKELETON_SPECS, JointSpec, is_fillable, is_tail_joint, joint_description,
                     joint_specs, landmark_description)
from .naming import FINGERS, PRESETS, lookup, name_index, preset_score, split_side
from .structure import StructureMatch, match_structure, neck_starts_chest

__all__ = [
    "FINGERS", "PRESETS", "SKELETON_SPECS", "STRUCTURE", "JointSpec", "MappingError", "RigHierarchy",
    "RigMapping", "StructureMatch", "detect_preset", "fill_missing_joints", "finger_bone_names",
    "is_tail_joint", "joint_description", "joint_specs", "joints_from_bones", "landmark_description",
    "load_mapping_file", "mapping_status", "match_structure", "require_complete", "resolve_mapping",
    "rig_from_bvh", "split_side",
]

STRUCTURE = "structure"     # the preset name reported when the structural matcher mapped the rig
MIN_NAME_SCORE = 6          # fewer landmarks found by name: the rig's names follow no preset


class MappingError(ValueError):
    """A rig cannot be used as mapped (missing required joints, unknown bones, bad mapping file)."""


@dataclass
class RigMapping:
    """Model joint -> rig bone (its head, or its tail for `tail_joints`)."""

    joint_to_bone: dict[str, str]
    tail_joints: set[str]
    preset: str
    missing_required: list[str]
    missing_optional: list[str]
    coincident: set[str] = field(default_factory=set)      # unmapped joints read from their parent
    stale_overrides: dict[str, str] = field(default_factory=dict)  # override -> absent bone
    filled: set[str] = field(default_factory=set)          # unmapped joints placed from mapped ones
    finger_bones: dict[tuple[str, str], tuple[str, ...]] = field(default_factory=dict)
    # rest-pose points (rig space) of the mapped joints, and the skeleton's body landmarks
    # (root, left_hip, right_hip, head, feet): what `require_complete` checks the body against
    points: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    body: dict[str, object] = field(default_factory=dict, repr=False)

    def bone_joints(self) -> dict[str, str]:
        """Rig bone -> the model joint at its head (first joint in mapping order wins)."""
        out: dict[str, str] = {}
        for joint, bone in self.joint_to_bone.items():
            if joint not in self.tail_joints:
                out.setdefault(bone, joint)
        return out


# ---- building hierarchies ---------------------------------------------------------------------
def rig_from_bvh(motion, frame: int | None = None) -> RigHierarchy:
    """A BVH file's hierarchy: rest heads from its OFFSETs, or the pose of `frame` (FK) where the
    offsets do not describe a rest pose (files that key every joint, the iClone conversion)."""
    from ..motion.bvh import forward_kinematics

    sk = motion.skeleton
    if frame is None:
        heads = np.zeros((sk.num_joints, 3))
        for j, p in enumerate(sk.parents):
            heads[j] = sk.offsets[j] + (heads[p] if p >= 0 else 0.0)
    else:
        heads = forward_kinematics(motion)[int(frame)]
    return RigHierarchy(tuple(sk.names), tuple(sk.parents), heads)


# ---- presets ------------------------------------------------------------------------------
def _name_scores(rig: RigHierarchy) -> tuple[str, int]:
    index = name_index(rig.names)
    has_mixamo_ns = any(n.lower().startswith("mixamorig") for n in rig.names)
    best, best_score = "cmu_bvh", -1.0
    for name, preset in PRESETS.items():
        bonus = 0.5 if (name == "mixamo" and has_mixamo_ns) else 0.0
        score = preset_score(preset, index) + bonus
        if score > best_score:
            best, best_score = name, score
    return best, int(best_score)


def detect_preset(rig: RigHierarchy) -> tuple[str, int]:
    """The naming preset matching most of the rig's bones and how many landmarks it found; a rig
    whose names follow no preset reports ("structure", landmarks the structural matcher found)."""
    name, score = _name_scores(rig)
    if score < MIN_NAME_SCORE:
        match = match_structure(rig)
        if match is not None and len(match.landmarks) > score:
            return STRUCTURE, len(match.landmarks)
    return name, score


def _resolve_hit(rig: RigHierarchy, hit: tuple[str, bool] | None) -> tuple[str, bool] | None:
    """A tail reference on a rig without tails becomes the head of the bone's only child."""
    if hit is None or not hit[1] or rig.tails is not None:
        return hit
    return rig.tail_point(rig.index(hit[0]))


# ---- the mapping --------------------------------------------------------------------------
def _satisfied(skeleton: Skeleton, specs: dict[str, JointSpec], mapped: set[str]) -> set[str]:
    """Mapped joints plus the unmapped ones `fill_missing_joints` places well: coincident joints
    on a satisfied parent, and torso joints on an unbranched stretch between satisfied ones."""
    ok = set(mapped)
    kids: dict[int, list[int]] = {}
    for j, p in enumerate(skeleton.parents):
        kids.setdefault(p, []).append(j)
    for j, name in enumerate(skeleton.joint_names):
        p = skeleton.parents[j]
        if name in ok or p < 0 or skeleton.joint_names[p] not in ok or not is_fillable(specs[name]):
            continue
        if specs[name].coincident:
            ok.add(name)
            continue
        c = j
        while len(kids.get(c, [])) == 1:
            c = kids[c][0]
            if skeleton.joint_names[c] in mapped:
                ok.add(name)
                break
    return ok


def _finger_names(rig: RigHierarchy, preset_name: str | None) -> dict[tuple[str, str], tuple[str, ...]]:
    """{(side, finger): bones base->tip} found by name, the given preset tried first."""
    index = name_index(rig.names)
    order = [preset_name] if preset_name in PRESETS else []
    order += [p for p in PRESETS if p not in order]
    found: dict[tuple[str, str], tuple[str, ...]] = {}
    for side, s in (("left", "L"), ("right", "R")):
        for finger in FINGERS:
            for name in order:
                chain: list[str] = []
                for k in (1, 2, 3):
                    hit = lookup(PRESETS[name], f"{finger}{k}.{s}", index)
                    if hit is None or (chain and rig.parent_name(hit[0]) != chain[-1]):
                        break
                    chain.append(hit[0])
                if chain:
                    found[(side, finger)] = tuple(chain)
                    break
    return found


_LEG_LANDMARKS = ("hip_joint", "upleg", "knee", "ankle", "toe", "toe_end")


def _limb(landmark: str) -> str:
    """The body part a landmark belongs to: "leg.L", "arm.R" (hand included) or "torso"."""
    if landmark[-2:] not in (".L", ".R"):
        return "torso"
    return ("leg" if landmark[:-2] in _LEG_LANDMARKS else "arm") + landmark[-2:]


def _chest_top_by_arms(rig: RigHierarchy, specs: dict[str, JointSpec], joint_to_bone: dict[str, str],
                       tails: set[str], overrides: dict[str, str]) -> None:
    """A name preset's chest top moved down to the bone the arms hang from where the arms start
    nearer that bone's head than the neck bone's (a `Chest` carrying the arms at the neck base,
    `Neck` then being the mid neck); the bone's other head joints give it up."""
    by_landmark = {specs[j].landmark: j for j in joint_to_bone if j not in tails}
    top = by_landmark.get("chest_top")
    if top is None or top in overrides:
        return
    starts = []
    for side in ("L", "R"):
        joint = by_landmark.get(f"clavicle.{side}") or by_landmark.get(f"arm.{side}")
        if joint is None:
            return
        starts.append(rig.index(joint_to_bone[joint]))
    neck = rig.index(joint_to_bone[top])
    carrier = {rig.parents[b] for b in starts}
    if len(carrier) != 1 or rig.parents[neck] not in carrier or rig.parents[neck] < 0:
        return
    branch = rig.parents[neck]
    if neck_starts_chest(rig.heads[neck], rig.heads[branch], rig.heads[starts]):
        return
    for joint in [j for j, b in joint_to_bone.items() if b == rig.names[branch] and j not in tails]:
        if joint not in overrides:
            del joint_to_bone[joint]
    joint_to_bone[top] = rig.names[branch]
    mid = next((j for j, s in specs.items() if s.landmark == "neck_mid"), None)
    if mid is not None and mid not in joint_to_bone and mid not in overrides:
        joint_to_bone[mid] = rig.names[neck]


def resolve_mapping(rig: RigHierarchy, skeleton: Skeleton, preset: str = "auto",
                    overrides: dict[str, str] | None = None) -> RigMapping:
    """The mapping of `skeleton`'s joints onto `rig`: overrides, then the naming preset ("auto":
    the best one), then, for "auto", the structural matcher for the joints still unmapped."""
    if preset not in PRESETS and preset not in ("auto", STRUCTURE):
        raise MappingError(f"unknown mapping preset {preset!r}; use 'auto', {STRUCTURE!r} or one "
                           f"of {sorted(PRESETS)}")
    overrides = dict(overrides or {})
    specs = joint_specs(skeleton)
    if preset == "auto":
        preset_name, score = _name_scores(rig)
    else:
        preset_name, score = preset, 0
    index = name_index(rig.names)
    joint_to_bone: dict[str, str] = {}
    tails: set[str] = set()
    stale: dict[str, str] = {}

    def put(joint: str, hit: tuple[str, bool]) -> None:
        joint_to_bone[joint] = hit[0]
        if hit[1]:
            tails.add(joint)

    for joint in skeleton.joint_names:
        spec = specs[joint]
        if joint in overrides:
            bone = overrides[joint]
            if bone and bone in rig:
                put(joint, (bone, is_tail_joint(spec) and rig.tails is not None))
            elif bone:
                stale[joint] = bone
            if bone == "" or joint in joint_to_bone:
                continue
        if preset_name in PRESETS:
            hit = None
            if spec.landmark is not None:
                hit = _resolve_hit(rig, lookup(PRESETS[preset_name], spec.landmark, index))
            elif joint in rig:
                hit = (joint, False)
            if hit is not None:
                put(joint, hit)

    if preset_name in PRESETS:
        _chest_top_by_arms(rig, specs, joint_to_bone, tails, overrides)
    used_name = preset_name
    match = None
    rejected: set[str] = set()
    ok = _satisfied(skeleton, specs, set(joint_to_bone))
    needs = [j for j in skeleton.joint_names if specs[j].required and j not in ok]
    if preset == STRUCTURE or (preset == "auto" and needs):
        match = match_structure(rig)
    if match is not None and preset == "auto" and score < MIN_NAME_SCORE:
        # a few names that happen to match a preset do not outvote the structure
        for joint in [j for j in joint_to_bone if j not in overrides]:
            del joint_to_bone[joint]
            tails.discard(joint)
    if match is not None:
        heads_used = {b for j, b in joint_to_bone.items() if j not in tails}
        # a limb where the names and the structure disagree is left to the names
        for joint, bone in joint_to_bone.items():
            lm = specs[joint].landmark
            if joint in overrides or lm is None or lm not in match.landmarks:
                continue
            if _resolve_hit(rig, match.landmarks[lm]) != (bone, joint in tails):
                rejected.add(_limb(lm))
        added = 0
        for joint in skeleton.joint_names:
            spec = specs[joint]
            if joint in joint_to_bone or overrides.get(joint) == "" or spec.landmark is None \
                    or _limb(spec.landmark) in rejected:
                continue
            hit = _resolve_hit(rig, match.landmarks.get(spec.landmark))
            if hit is None or (not hit[1] and hit[0] in heads_used):
                continue
            put(joint, hit)
            added += 1
            if not hit[1]:
                heads_used.add(hit[0])
        if added:
            used_name = STRUCTURE if (preset == STRUCTURE or score < MIN_NAME_SCORE) \
                else f"{preset_name}+{STRUCTURE}"

    mapped = set(joint_to_bone)
    ok = _satisfied(skeleton, specs, mapped)
    unmapped = [j for j in skeleton.joint_names if j not in mapped]
    by_name = _finger_names(rig, preset_name if used_name != STRUCTURE else None)
    by_structure = {} if match is None else {
        k: v for k, v in match.fingers.items() if _limb("wrist." + k[0][0].upper()) not in rejected}
    first, second = (by_name, by_structure) if used_name != STRUCTURE else (by_structure, by_name)
    fingers = dict(first)
    for key, bones in second.items():
        if not any(k[0] == key[0] for k in first):  # a side the first source found no finger on
            fingers[key] = bones
    fingers = {k: fingers[k] for k in sorted(fingers, key=lambda k: (k[0] != "left",
                                                                      FINGERS.index(k[1])))}
    points = {}
    for joint, bone in joint_to_bone.items():
        b = rig.index(bone)
        points[joint] = np.array(rig.tails[b] if joint in tails and rig.tails is not None else rig.heads[b])
    body = {"root": skeleton.root, "left_hip": skeleton.left_hip, "right_hip": skeleton.right_hip,
            "feet": tuple(skeleton.feet), "head": "Head" if "Head" in skeleton.joint_names else None,
            # an armature's rest pose is a pose; a BVH's offsets are one only without position channels
            "pose_known": rig.tails is not None, "outside": []}
    root_bone = joint_to_bone.get(skeleton.root)
    if root_bone is not None:
        top = rig.index(root_bone)
        for joint in [body["head"], skeleton.left_hip, skeleton.right_hip, *skeleton.feet]:
            if joint in joint_to_bone:
                b = rig.index(joint_to_bone[joint])
                while b >= 0 and b != top:
                    b = rig.parents[b]
                if b != top:
                    body["outside"].append(joint)
    return RigMapping(
        joint_to_bone=joint_to_bone, tail_joints=tails, preset=used_name,
        missing_required=[j for j in unmapped if specs[j].required and j not in ok],
        missing_optional=[j for j in unmapped if not (specs[j].required and j not in ok)],
        coincident={j for j in unmapped if specs[j].coincident},
        stale_overrides=stale, filled={j for j in unmapped if j in ok}, finger_bones=fingers,
        points=points, body=body)


def finger_bone_names(rig: RigHierarchy, mapping: RigMapping | None = None
                      ) -> dict[tuple[str, str], list[str]]:
    """{(side "left"/"right", finger): bone names base->tip} of the rig's fingers."""
    if mapping is not None:
        return {k: list(v) for k, v in mapping.finger_bones.items()}
    return {k: list(v) for k, v in _finger_names(rig, None).items()}


DEFAULT_FIX = ("map them (the ReMoS panel's bone mapping list in Blender, --mapping FILE.json on "
               "the command line) or rename the bones to a supported convention, and try again")


def shared_bones(mapping: RigMapping) -> dict[str, list[str]]:
    """{bone point: the model joints it stands for} where one bone's head (or tail) stands for several."""
    users: dict[str, list[str]] = {}
    for joint, bone in mapping.joint_to_bone.items():
        users.setdefault(f"the {'tail' if joint in mapping.tail_joints else 'head'} of {bone!r}", []).append(joint)
    return {point: joints for point, joints in users.items() if len(joints) > 1}


def body_problem(mapping: RigMapping) -> str | None:
    """Why the mapping makes no plausible body, or None: the head, hips and feet must hang below the
    root's bone in the hierarchy, the left and right hips must be apart, and where the rig's rest
    pose is a real pose (an armature) the head and the feet lie on opposite sides of the hips, each
    foot on the feet's side (sign-free, so any up axis)."""
    points, body = mapping.points, mapping.body
    root, head = body.get("root"), body.get("head")
    if body.get("outside"):
        outside = body["outside"]
        return (f"{', '.join(outside)} {'is' if len(outside) == 1 else 'are'} mapped to bones that do not hang below "
                f"{root}'s bone {mapping.joint_to_bone.get(root)!r} in the hierarchy: is {root} (or "
                f"{outside[0]}) mapped to the right bone?")
    if root not in points or len(points) < 2:
        return None
    hips = points[root]
    size = float(np.ptp(np.array(list(points.values())), axis=0).max())
    left, right = body.get("left_hip"), body.get("right_hip")
    if left in points and right in points and np.linalg.norm(points[left] - points[right]) < 1e-3 * size:
        return f"{left} and {right} are at one point of the rest pose: map them to the two hip (thigh) bones"
    feet = [f for f in body.get("feet", ()) if f in points]
    if not body.get("pose_known") or head not in points or not feet:
        return None
    up = points[head] - hips
    down = np.mean([points[f] for f in feet], axis=0) - hips
    if float(up @ down) > -0.3 * np.linalg.norm(up) * np.linalg.norm(down):
        return (f"in the rest pose {head} and the feet ({', '.join(feet)}) are not on opposite sides of "
                f"{root}: are {root} and {head} (or the legs) mapped to the right bones?")
    above = [f for f in feet if float((points[f] - hips) @ up) >= 0]
    if above:
        return f"in the rest pose {', '.join(above)} {'is' if len(above) == 1 else 'are'} not below {root}"
    return None


def require_complete(mapping: RigMapping, rig_label: str, how_to_fix: str = DEFAULT_FIX) -> None:
    """Raise MappingError naming the rig and its unmapped required joints, the joints that share one
    bone, or what makes its mapped rest pose no plausible body (the same rule in the CLI and add-on)."""
    if not mapping.missing_required:
        shared = shared_bones(mapping)
        if shared:
            raise MappingError(f"{rig_label}: a bone stands for at most one model joint, but " + "; ".join(
                f"{point} stands for {', '.join(joints)}" for point, joints in shared.items())
                + f". {how_to_fix[:1].upper()}{how_to_fix[1:]}.")
        problem = body_problem(mapping)
        if problem:
            raise MappingError(f"{rig_label}: the mapping makes no plausible body: {problem}. "
                               f"{how_to_fix[:1].upper()}{how_to_fix[1:]}.")
        return
    msg = (f"{rig_label}: no bone is mapped to the required joint(s) "
           f"{', '.join(mapping.missing_required)} (naming preset {mapping.preset!r}). "
           f"{how_to_fix[:1].upper()}{how_to_fix[1:]}.")
    if mapping.stale_overrides:
        msg += " Overrides name bones that no longer exist: " + ", ".join(
            f"{j} -> {b!r}" for j, b in mapping.stale_overrides.items()) + "."
    raise MappingError(msg)


def mapping_status(mapping: RigMapping, skeleton: Skeleton) -> str:
    """One line for the UI: missing required joints, or what is filled in and what is skipped."""
    if mapping.missing_required:
        return "Missing required: " + ", ".join(mapping.missing_required)
    hands = set(skeleton.hand_names)
    body = [j for j in mapping.missing_optional if j not in hands]
    fingers = [j for j in mapping.missing_optional if j in hands]
    parts = []
    if body:
        parts.append(f"{len(body)} body joint{'s' if len(body) != 1 else ''} placed from their "
                     f"neighbours ({', '.join(body)})")
    if fingers:
        parts.append(f"{len(fingers)} finger joint{'s' if len(fingers) != 1 else ''} unmapped "
                     "(fingers skipped)")
    return "Complete" + ("; " + "; ".join(parts) if parts else "")


# ---- mapping files ------------------------------------------------------------------------
def load_mapping_file(path, skeleton: Skeleton | None = None, rig: RigHierarchy | None = None
                      ) -> dict[str, str]:
    """A JSON mapping file {model joint: bone} ("" or null: deliberately unmapped), checked
    against the skeleton's joints and the rig's bones where given."""
    path = Path(path)
    if not path.is_file():
        raise MappingError(f"mapping file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig")
        if len(text) > MAX_MAPPING_CHARS:
            raise MappingError(f"mapping file {path} holds {len(text)} characters; a mapping of a body's joints "
                               f"is a few kB (at most {MAX_MAPPING_CHARS})")
        depth = _nesting(text)
        if depth > 2:
            raise MappingError(f"mapping file {path} nests {depth} levels deep; it must hold one flat JSON "
                               'object {"model joint": "bone", ...}')
        data = json.loads(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingError(f"cannot read mapping file {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise MappingError(f"mapping file {path} is not valid JSON (line {exc.lineno}, column "
                           f"{exc.colno}: {exc.msg})") from None
    if not isinstance(data, dict):
        raise MappingError(f"mapping file {path} must hold one JSON object "
                           f'{{"model joint": "bone", ...}}; it holds a {type(data).__name__}')
    out: dict[str, str] = {}
    for joint, bone in data.items():
        if bone is None:
            bone = ""
        if not isinstance(bone, str):
            raise MappingError(f"mapping file {path}: joint {joint!r} maps to {bone!r}; bone names "
                               'must be strings ("" or null leaves the joint unmapped)')
        out[joint] = bone
    if skeleton is not None:
        unknown = [j for j in out if j not in skeleton.joint_names]
        if unknown:
            hint = _close(unknown[0], skeleton.joint_names)
            raise MappingError(f"mapping file {path}: {unknown} are not joints of skeleton "
                               f"{skeleton.name!r}{hint}; its joints are {list(skeleton.joint_names)}")
    if rig is not None:
        absent = [b for b in out.values() if b and b not in rig]
        if absent:
            raise MappingError(f"mapping file {path}: the rig has no bone(s) {absent}"
                               f"{_close(absent[0], rig.names)}")
    return out


MAX_MAPPING_CHARS = 1_000_000


def _nesting(text: str) -> int:
    """The deepest nesting of JSON brackets in `text` (outside strings), counted without recursion."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _close(name: str, choices) -> str:
    near = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


# ---- joint fill-in ------------------------------------------------------------------------
def _rest_offsets(skeleton: Skeleton) -> np.ndarray | None:
    """(J,) rest offset lengths of the skeleton where the project has them (cmu)."""
    if skeleton.name != "cmu" or set(CMU_REST_OFFSETS_M) != set(skeleton.joint_names):
        return None
    return np.array([np.linalg.norm(CMU_REST_OFFSETS_M[n]) for n in skeleton.joint_names])


def fill_missing_joints(positions: np.ndarray, mapping: RigMapping, skeleton: Skeleton,
                        bone_vectors: np.ndarray | None = None) -> np.ndarray:
    """(F, J, 3) joints with the ones the rig lacks placed from those it has.

    - coincident joints (zero offset in the model's data, e.g. CMU LHipJoint, Neck,
      LeftShoulder) always take their parent's position, mapped or not (a Mixamo clavicle
      head is off the chest line, the model's data never is);
    - other unmapped joints lie on the straight line from their parent to their nearest mapped
      descendant, evenly spaced by joint hops (e.g. CMU Neck1 between Neck and Head);
    - unmapped leaves continue from their parent along `bone_vectors` (tail - head of the bone
      mapped at the parent, where known), else along the parent's own segment scaled by the
      skeleton's rest proportions (half of it where the skeleton has none).
    Values of unmapped joints in `positions` are ignored.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (skeleton.num_joints, 3):
        raise ValueError(f"positions must have shape (frames, {skeleton.num_joints}, 3); got "
                         f"{positions.shape}")
    out = positions.copy()
    names = skeleton.joint_names
    heads = {j for j, n in enumerate(names) if n in mapping.joint_to_bone and n not in mapping.tail_joints}
    mapped = {j for j, n in enumerate(names) if n in mapping.joint_to_bone}
    children: dict[int, list[int]] = {}
    for j, p in enumerate(skeleton.parents):
        children.setdefault(p, []).append(j)
    specs = joint_specs(skeleton)
    rest = _rest_offsets(skeleton)
    for j, name in enumerate(names):
        p = skeleton.parents[j]
        if specs[name].coincident and p >= 0:  # where the model's data has it, mapped or not
            out[:, j] = out[:, p]
            continue
        if j in mapped:
            continue
        if p < 0:
            raise MappingError(f"the root joint {name!r} is not mapped to a bone")
        hit = _nearest_mapped_descendant(j, children, mapped)
        if hit is not None:
            d, hops = hit
            out[:, j] = out[:, p] + (out[:, d] - out[:, p]) / (hops + 1)
        elif p in heads and bone_vectors is not None and np.isfinite(bone_vectors[:, p]).all():
            out[:, j] = out[:, p] + bone_vectors[:, p]
        else:
            pp = skeleton.parents[p]
            scale = 0.5
            if rest is not None and rest[p] > 1e-9:
                scale = float(rest[j] / rest[p])
            out[:, j] = out[:, p] + scale * (out[:, p] - out[:, pp]) if pp >= 0 else out[:, p]
    return out


def _nearest_mapped_descendant(j: int, children, mapped) -> tuple[int, int] | None:
    """(joint, hops) of the closest mapped joint below j (breadth first, skeleton order)."""
    level, hops = list(children.get(j, [])), 1
    while level:
        for c in level:
            if c in mapped:
                return c, hops
        level = [g for c in level for g in children.get(c, [])]
        hops += 1
    return None


def joints_from_bones(heads: np.ndarray, tails: np.ndarray | None, bone_index: dict[str, int],
                      mapping: RigMapping, skeleton: Skeleton) -> np.ndarray:
    """(F, J, 3) model joints from per-frame bone heads/tails (F, B, 3), the lacking ones filled."""
    heads = np.asarray(heads, dtype=np.float64)
    n, J = heads.shape[0], skeleton.num_joints
    out = np.full((n, J, 3), np.nan)
    vectors = np.full((n, J, 3), np.nan)
    for j, name in enumerate(skeleton.joint_names):
        bone = mapping.joint_to_bone.get(name)
        if bone is None:
            continue
        if bone not in bone_index:
            raise MappingError(f"mapped bone {bone!r} (joint {name!r}) is not in the rig")
        b = bone_index[bone]
        if name in mapping.tail_joints:
            if tails is None:
                raise MappingError(f"joint {name!r} reads the tail of bone {bone!r}, but the rig "
                                   "has no tails")
            out[:, j] = tails[:, b]
        else:
            out[:, j] = heads[:, b]
            if tails is not None:
                vectors[:, j] = tails[:, b] - heads[:, b]
    return fill_missing_joints(out, mapping, skeleton, vectors if tails is not None else None)
