"""Which rig bone stands for each model joint: naming presets, auto-detection and overrides.

Model joints are first named by a convention-free *landmark* ("knee.L", "chest_top", ...);
each naming preset (CMU/BVH import, Mixamo, Rigify DEF-, Unreal mannequin, SMPL-X) says which
bone's head (or tail, for end sites) sits on each landmark. Bone names are compared after
side normalization (`.L/.R`, `_l/_r`, `Left/Right`, `left_/right_`, `L_/R_`, CMU's `LHip`),
namespace stripping (`mixamorig:`) and case folding, so `DEF-thigh_l` finds `DEF-thigh.L`.
Per-rig overrides live on the armature object as `obj["remos_mapping"]` (a JSON string
{joint: bone}, "" = deliberately unmapped) and win over the preset.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field


from ._core import core_module

Skeleton = core_module("skeleton").Skeleton

OVERRIDE_KEY = "remos_mapping"
PRESET_KEY = "remos_preset"  # optional: force a naming preset instead of auto-detection
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


class MappingError(ValueError):
    """A rig cannot be used as mapped (missing required joints, unknown bones)."""


# ---- side normalization -------------------------------------------------------------------
_SEP = re.compile(r"[._\-\s|]+")
_SIDE_TOKENS = {"l": "L", "left": "L", "r": "R", "right": "R"}


def split_side(name: str) -> tuple[str, str | None]:
    """(core, side) of a bone name: namespace dropped, side token removed, lower alnum core."""
    base = name.rsplit(":", 1)[-1]
    side = None
    m = re.match(r"^(?i:(left|right))(?=.)", base) or re.match(r"^([LR])(?=[A-Z][a-z])", base)
    if m:
        side = m.group(1)[0].upper()
        base = base[m.end():]
    tokens = [t for t in _SEP.split(base) if t]
    kept = []
    for t in tokens:
        s = _SIDE_TOKENS.get(t.lower())
        if s is not None and side is None:
            side = s
        elif s is None:
            kept.append(t)
    if not kept:  # a bone literally called "Left" or "L"
        kept, side = tokens, None
    return "".join(kept).lower(), side


# ---- landmarks and presets ----------------------------------------------------------------
# A reference is (bone name written for the LEFT side, at_tail). ".S" landmarks are sided.
_Ref = tuple[str, bool]
H, T = False, True


def _fingers(fmt: dict[str, str], numbers=("1", "2", "3")) -> dict[str, tuple[_Ref, ...]]:
    out = {}
    for finger in FINGERS:
        if finger not in fmt:
            continue
        for k, num in enumerate(numbers, 1):
            out[f"{finger}{k}.S"] = ((fmt[finger].format(n=num), H),)
        out[f"{finger}_tip.S"] = ((fmt[finger].format(n=numbers[-1]), T),)
    return out


PRESETS: dict[str, dict[str, tuple[_Ref, ...]]] = {
    # Blender's BVH importer keeps the file's joint names; CMU conversion names here.
    "cmu_bvh": {
        "pelvis": (("Hips", H),), "hip_joint.S": (("LHipJoint", H),),
        "upleg.S": (("LeftUpLeg", H),), "knee.S": (("LeftLeg", H),),
        "ankle.S": (("LeftFoot", H),), "toe.S": (("LeftToeBase", H),),
        "toe_end.S": (("LeftToeBase", T),),
        "spine_base": (("LowerBack", H),), "spine_mid": (("Spine", H),),
        "chest_top": (("Spine1", H),), "neck": (("Neck", H),), "neck_mid": (("Neck1", H),),
        "head": (("Head", H),), "head_end": (("Head", T),),
        "clavicle.S": (("LeftShoulder", H),), "arm.S": (("LeftArm", H),),
        "elbow.S": (("LeftForeArm", H),), "wrist.S": (("LeftHand", H),),
        "finger_base.S": (("LeftFingerBase", H),),
        "index1.S": (("LeftHandIndex1", H),), "index_tip.S": (("LeftHandIndex1", T),),
        "thumb1.S": (("LThumb", H),), "thumb_tip.S": (("LThumb", T),),
    },
    "mixamo": {
        "pelvis": (("mixamorig:Hips", H),),
        "upleg.S": (("mixamorig:LeftUpLeg", H),), "knee.S": (("mixamorig:LeftLeg", H),),
        "ankle.S": (("mixamorig:LeftFoot", H),), "toe.S": (("mixamorig:LeftToeBase", H),),
        "toe_end.S": (("mixamorig:LeftToe_End", H), ("mixamorig:LeftToeBase", T)),
        "spine_low": (("mixamorig:Spine", H),), "spine_mid": (("mixamorig:Spine1", H),),
        "spine_upper": (("mixamorig:Spine2", H),), "chest_top": (("mixamorig:Neck", H),),
        "head": (("mixamorig:Head", H),),
        "head_end": (("mixamorig:HeadTop_End", H), ("mixamorig:Head", T)),
        "clavicle.S": (("mixamorig:LeftShoulder", H),), "arm.S": (("mixamorig:LeftArm", H),),
        "elbow.S": (("mixamorig:LeftForeArm", H),), "wrist.S": (("mixamorig:LeftHand", H),),
        **_fingers({f: "mixamorig:LeftHand" + f.capitalize() + "{n}" for f in FINGERS}),
    },
    "rigify": {
        "pelvis": (("DEF-spine", H),),
        "upleg.S": (("DEF-thigh.L", H),), "knee.S": (("DEF-shin.L", H),),
        "ankle.S": (("DEF-foot.L", H),), "toe.S": (("DEF-toe.L", H),),
        "toe_end.S": (("DEF-toe.L", T),),
        "spine_low": (("DEF-spine.001", H),), "spine_mid": (("DEF-spine.002", H),),
        "spine_upper": (("DEF-spine.003", H),),
        "chest_top": (("DEF-spine.004", H), ("DEF-spine.003", T)),
        "neck_mid": (("DEF-spine.005", H),),
        "head": (("DEF-spine.006", H),), "head_end": (("DEF-spine.006", T),),
        "clavicle.S": (("DEF-shoulder.L", H),), "arm.S": (("DEF-upper_arm.L", H),),
        "elbow.S": (("DEF-forearm.L", H),), "wrist.S": (("DEF-hand.L", H),),
        **_fingers({"thumb": "DEF-thumb.0{n}.L", "index": "DEF-f_index.0{n}.L",
                    "middle": "DEF-f_middle.0{n}.L", "ring": "DEF-f_ring.0{n}.L",
                    "pinky": "DEF-f_pinky.0{n}.L"}),
    },
    "unreal": {
        "pelvis": (("pelvis", H),),
        "upleg.S": (("thigh_l", H),), "knee.S": (("calf_l", H),),
        "ankle.S": (("foot_l", H),), "toe.S": (("ball_l", H),), "toe_end.S": (("ball_l", T),),
        "spine_low": (("spine_01", H),), "spine_mid": (("spine_02", H),),
        "spine_upper": (("spine_03", H),), "chest_top": (("neck_01", H),),
        "neck_mid": (("neck_02", H),),
        "head": (("head", H),), "head_end": (("head", T),),
        "clavicle.S": (("clavicle_l", H),), "arm.S": (("upperarm_l", H),),
        "elbow.S": (("lowerarm_l", H),), "wrist.S": (("hand_l", H),),
        **_fingers({f: f + "_0{n}_l" for f in FINGERS}),
    },
    # SMPL-X joint names: *_collar is the clavicle, *_shoulder the upper-arm joint.
    "smplx": {
        "pelvis": (("pelvis", H),),
        "upleg.S": (("left_hip", H),), "knee.S": (("left_knee", H),),
        "ankle.S": (("left_ankle", H),), "toe.S": (("left_foot", H),),
        "toe_end.S": (("left_foot", T),),
        "spine_low": (("spine1", H),), "spine_mid": (("spine2", H),),
        "spine_upper": (("spine3", H),), "chest_top": (("neck", H),),
        "head": (("head", H),), "head_end": (("head", T),),
        "clavicle.S": (("left_collar", H),), "arm.S": (("left_shoulder", H),),
        "elbow.S": (("left_elbow", H),), "wrist.S": (("left_wrist", H),),
        **_fingers({f: "left_" + f + "{n}" for f in FINGERS}),
    },
}


@dataclass(frozen=True)
class JointSpec:
    """How a model joint is found on a rig."""

    landmark: str | None    # None: never on a rig bone of its own
    required: bool = False
    coincident: bool = False  # sits on its parent joint in the model's data (zero offset)


def _cmu_specs() -> dict[str, JointSpec]:
    specs = {"Hips": JointSpec("pelvis", True), "LowerBack": JointSpec("spine_base", coincident=True),
             "Spine": JointSpec("spine_mid"), "Spine1": JointSpec("chest_top", True),
             "Neck": JointSpec("neck", coincident=True), "Neck1": JointSpec("neck_mid"),
             "Head": JointSpec("head", True)}
    for s, p, c in (("L", "Left", "L"), ("R", "Right", "R")):
        specs.update({
            f"{c}HipJoint": JointSpec(f"hip_joint.{s}", coincident=True),
            f"{p}UpLeg": JointSpec(f"upleg.{s}", True), f"{p}Leg": JointSpec(f"knee.{s}", True),
            f"{p}Foot": JointSpec(f"ankle.{s}", True), f"{p}ToeBase": JointSpec(f"toe.{s}"),
            f"{p}Shoulder": JointSpec(f"clavicle.{s}", coincident=True),
            f"{p}Arm": JointSpec(f"arm.{s}", True), f"{p}ForeArm": JointSpec(f"elbow.{s}", True),
            f"{p}Hand": JointSpec(f"wrist.{s}", True),
            f"{p}HandIndex1": JointSpec(f"index1.{s}"),
            f"{p}HandIndex1End": JointSpec(f"index_tip.{s}"),
            f"{c}ThumbEnd": JointSpec(f"thumb_tip.{s}"),
        })
    return specs


def _remocap_specs() -> dict[str, JointSpec]:
    # Designed from the ReMoCap joint list (no ReMoCap rig was available to check against).
    specs = {"Hips": JointSpec("pelvis", True), "Spine": JointSpec("spine_low"),
             "Spine1": JointSpec("spine_mid"), "Spine2": JointSpec("spine_upper"),
             "Spine3": JointSpec(None), "Neck": JointSpec("chest_top", True),
             "Spine4": JointSpec(None), "Head": JointSpec("head", True),
             "HeadEnd": JointSpec("head_end")}
    for s, p in (("L", "Left"), ("R", "Right")):
        specs.update({
            f"{p}Shoulder": JointSpec(f"clavicle.{s}"), f"{p}Arm": JointSpec(f"arm.{s}", True),
            f"{p}ForeArm": JointSpec(f"elbow.{s}", True), f"{p}Hand": JointSpec(f"wrist.{s}", True),
            f"{p}UpLeg": JointSpec(f"upleg.{s}", True), f"{p}Leg": JointSpec(f"knee.{s}", True),
            f"{p}Foot": JointSpec(f"ankle.{s}", True), f"{p}ToeBase": JointSpec(f"toe.{s}"),
            f"{p}ToeBaseEnd": JointSpec(f"toe_end.{s}"),
            f"{p}HandWrist": JointSpec(None, coincident=True),
        })
        for finger in FINGERS:
            specs[f"{p}Hand{finger.capitalize()}1"] = JointSpec(f"{finger}1.{s}")
            specs[f"{p}Hand{finger.capitalize()}3End"] = JointSpec(f"{finger}_tip.{s}")
    return specs


def _somof_specs() -> dict[str, JointSpec]:
    specs = {"Pelvis": JointSpec("pelvis", True), "Neck": JointSpec("chest_top", True)}
    for s, p in (("L", "Left"), ("R", "Right")):
        specs.update({
            f"{p}Hip": JointSpec(f"upleg.{s}", True), f"{p}Knee": JointSpec(f"knee.{s}", True),
            f"{p}Ankle": JointSpec(f"ankle.{s}", True),
            f"{p}Shoulder": JointSpec(f"arm.{s}", True), f"{p}Elbow": JointSpec(f"elbow.{s}", True),
            f"{p}Wrist": JointSpec(f"wrist.{s}", True),
        })
    return specs


SKELETON_SPECS = {"cmu": _cmu_specs, "remocap": _remocap_specs, "somof": _somof_specs}
_TAIL_LANDMARKS = ("_tip.", "toe_end.", "head_end")


def joint_specs(skeleton: Skeleton) -> dict[str, JointSpec]:
    """Landmark specs for every joint of a skeleton (unknown skeletons: match by joint name)."""
    make = SKELETON_SPECS.get(skeleton.name)
    specs = make() if make is not None else {}
    if set(specs) != set(skeleton.joint_names):  # custom skeleton or renamed joints
        landmarks = {skeleton.root, skeleton.left_wrist, skeleton.right_wrist, skeleton.left_hip,
                     skeleton.right_hip, skeleton.left_shoulder, skeleton.right_shoulder}
        specs = {n: specs.get(n, JointSpec(None, required=n in landmarks))
                 for n in skeleton.joint_names}
    return specs


def is_tail_joint(spec: JointSpec) -> bool:
    """Whether the joint sits on a bone's tail (end sites: finger tips, toe/head ends)."""
    return spec.landmark is not None and any(k in spec.landmark for k in _TAIL_LANDMARKS)


# ---- rig lookups --------------------------------------------------------------------------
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


def _rig_index(obj) -> dict[tuple[str, str | None], str]:
    index: dict[tuple[str, str | None], str] = {}
    for name in bone_names_parent_first(obj):
        index.setdefault(split_side(name), name)
    return index


def _resolve_ref(ref: _Ref, side: str | None, index) -> tuple[str, bool] | None:
    core, ref_side = split_side(ref[0])
    want = side if ref_side is not None else None
    name = index.get((core, want))
    return (name, ref[1]) if name is not None else None


def _lookup(preset: dict, landmark: str, index) -> tuple[str, bool] | None:
    if landmark.endswith(".L") or landmark.endswith(".R"):
        refs, side = preset.get(landmark[:-2] + ".S", ()), landmark[-1]
    else:
        refs, side = preset.get(landmark, ()), None
    for ref in refs:
        hit = _resolve_ref(ref, side, index)
        if hit is not None:
            return hit
    return None


def _check_armature(obj) -> None:
    if obj is None:
        raise MappingError("no armature given: pick an armature object in the ReMoS panel")
    if getattr(obj, "type", None) != "ARMATURE":
        raise MappingError(f"object {obj.name!r} is a {obj.type.lower()}, not an armature: "
                           "pick an armature in the ReMoS panel")


def detect_preset(obj) -> tuple[str, int]:
    """The naming preset matching most of the rig's bones, and how many landmarks it found."""
    _check_armature(obj)
    index = _rig_index(obj)
    has_mixamo_ns = any(n.lower().startswith("mixamorig") for n in obj.data.bones.keys())
    best, best_score = "cmu_bvh", -1.0
    for name, preset in PRESETS.items():
        score = 0
        for landmark in preset:
            sides = ("L", "R") if landmark.endswith(".S") else (None,)
            for side in sides:
                key = landmark[:-2] + "." + side if side else landmark
                score += _lookup(preset, key, index) is not None
        bonus = 0.5 if (name == "mixamo" and has_mixamo_ns) else 0.0
        if score + bonus > best_score:
            best, best_score = name, score + bonus
    return best, int(best_score)


# ---- the mapping --------------------------------------------------------------------------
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

    def bone_joints(self) -> dict[str, str]:
        """Rig bone -> the model joint at its head (first joint in mapping order wins)."""
        out: dict[str, str] = {}
        for joint, bone in self.joint_to_bone.items():
            if joint not in self.tail_joints:
                out.setdefault(bone, joint)
        return out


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


def resolve_mapping(obj, skeleton: Skeleton) -> RigMapping:
    """The mapping of `skeleton`'s joints onto `obj`: detected preset plus stored overrides."""
    _check_armature(obj)
    forced = obj.get(PRESET_KEY)
    if forced:
        if forced not in PRESETS:
            raise MappingError(f"armature {obj.name!r}: custom property {PRESET_KEY!r} names "
                               f"unknown preset {forced!r}; use one of {sorted(PRESETS)}")
        preset_name = str(forced)
    else:
        preset_name, _ = detect_preset(obj)
    preset = PRESETS[preset_name]
    index = _rig_index(obj)
    bones = obj.data.bones
    overrides = get_overrides(obj)
    specs = joint_specs(skeleton)
    joint_to_bone: dict[str, str] = {}
    tails: set[str] = set()
    stale: dict[str, str] = {}
    for joint in skeleton.joint_names:
        spec = specs[joint]
        hit = None
        if joint in overrides:
            bone = overrides[joint]
            if bone and bone in bones:
                hit = (bone, is_tail_joint(spec))
            elif bone:
                stale[joint] = bone
        if hit is None and overrides.get(joint) != "":
            if spec.landmark is not None:
                hit = _lookup(preset, spec.landmark, index)
            elif joint in bones:
                hit = (joint, False)
        if hit is not None:
            joint_to_bone[joint] = hit[0]
            if hit[1]:
                tails.add(joint)
    unmapped = [j for j in skeleton.joint_names if j not in joint_to_bone]
    return RigMapping(
        joint_to_bone=joint_to_bone, tail_joints=tails, preset=preset_name,
        missing_required=[j for j in unmapped if specs[j].required],
        missing_optional=[j for j in unmapped if not specs[j].required],
        coincident={j for j in unmapped if specs[j].coincident},
        stale_overrides=stale)


def require_complete(mapping: RigMapping, obj) -> None:
    """Raise MappingError naming the armature and its unmapped required joints, if any."""
    if not mapping.missing_required:
        return
    msg = (f"armature {obj.name!r}: no bone is mapped to the required joint(s) "
           f"{', '.join(mapping.missing_required)} (detected naming preset "
           f"{mapping.preset!r}). Map them in the ReMoS panel's bone mapping list "
           "(or rename the bones to a supported convention) and try again.")
    if mapping.stale_overrides:
        msg += " Overrides name bones that no longer exist: " + ", ".join(
            f"{j} -> {b!r}" for j, b in mapping.stale_overrides.items()) + "."
    raise MappingError(msg)


# ---- fingers ------------------------------------------------------------------------------
def finger_bone_names(obj, mapping: RigMapping | None = None) -> dict[tuple[str, str], list[str]]:
    """{(side "left"/"right", finger): bone names base->tip} found on the rig by name."""
    _check_armature(obj)
    index = _rig_index(obj)
    order = [mapping.preset] if mapping is not None and mapping.preset in PRESETS else []
    order += [p for p in PRESETS if p not in order]
    found: dict[tuple[str, str], list[str]] = {}
    for side, s in (("left", "L"), ("right", "R")):
        for finger in FINGERS:
            for name in order:
                preset = PRESETS[name]
                chain = []
                for k in (1, 2, 3):
                    hit = _lookup(preset, f"{finger}{k}.{s}", index)
                    if hit is None or (chain and bones_parent(obj, hit[0]) != chain[-1]):
                        break
                    chain.append(hit[0])
                if chain:
                    found[(side, finger)] = chain
                    break
    return found


def bones_parent(obj, bone_name: str) -> str | None:
    """Name of a bone's parent, or None."""
    parent = obj.data.bones[bone_name].parent
    return parent.name if parent is not None else None


def finger_chains(obj, mapping: RigMapping | None = None) -> list:
    """The rig's finger chains as `model_core.rig.rest.FingerChain` (indices in parent-first order)."""
    FingerChain = core_module("rig.rest").FingerChain

    order = {n: i for i, n in enumerate(bone_names_parent_first(obj))}
    return [FingerChain(side=side, finger=finger, bones=tuple(order[b] for b in chain))
            for (side, finger), chain in finger_bone_names(obj, mapping).items()]
