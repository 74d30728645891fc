"""Bone naming conventions: side normalization and the naming presets (landmark -> bone names).

A model joint is first named by a convention-free *landmark* ("knee.L", "chest_top", ...);
each naming preset says which bone's head (or tail, for end sites) sits on each landmark.
Bone names are compared after side normalization (`.L/.R`, `_l/_r`, `Left/Right`,
`left_/right_`, `L_/R_`, CMU's `LHip`), namespace stripping (`mixamorig:`) and case folding,
so `DEF-thigh_l` finds `DEF-thigh.L` and `UpperArm_L` finds `LeftUpperArm`.
"""
from __future__ import annotations

import re

from ..skeleton import FINGERS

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


# A reference is (bone name written for the LEFT side, at_tail). ".S" landmarks are sided.
Ref = tuple[str, bool]
H, T = False, True


def _fingers(fmt: dict[str, str | tuple[str, ...]], numbers=("1", "2", "3")) -> dict[str, tuple[Ref, ...]]:
    """Finger landmarks from per-finger name formats ({n} = phalanx); several formats allowed."""
    out: dict[str, tuple[Ref, ...]] = {}
    for finger in FINGERS:
        if finger not in fmt:
            continue
        fmts = (fmt[finger],) if isinstance(fmt[finger], str) else fmt[finger]
        for k, num in enumerate(numbers, 1):
            out[f"{finger}{k}.S"] = tuple((f.format(n=num), H) for f in fmts)
        out[f"{finger}_tip.S"] = tuple((f.format(n=numbers[-1]), T) for f in fmts)
    return out


def _merge(*tables: dict[str, tuple[Ref, ...]]) -> dict[str, tuple[Ref, ...]]:
    out: dict[str, tuple[Ref, ...]] = {}
    for table in tables:
        for k, refs in table.items():
            out[k] = out.get(k, ()) + refs
    return out


PRESETS: dict[str, dict[str, tuple[Ref, ...]]] = {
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
    # Game/Unity-humanoid style: UpperArm_L / LeftUpperArm, LowerLeg_L, Toes_L, Chest, ...
    # The Spine bone is the model's mid spine; Chest (or UpperChest) carries the clavicles.
    "humanoid": _merge({
        "pelvis": (("Hips", H), ("Pelvis", H)),
        "upleg.S": (("UpperLeg_L", H), ("Thigh_L", H)), "knee.S": (("LowerLeg_L", H), ("Calf_L", H)),
        "ankle.S": (("Foot_L", H),), "toe.S": (("Toes_L", H), ("Toe_L", H)),
        "toe_end.S": (("ToesEnd_L", H), ("Toes_End_L", H), ("Toes_L", T), ("Toe_L", T)),
        "spine_mid": (("Spine", H),), "spine_upper": (("UpperChest", H), ("Chest", H)),
        "chest_top": (("Neck", H),), "head": (("Head", H),),
        "head_end": (("HeadEnd", H), ("Head_End", H), ("HeadTop", H), ("Head", T)),
        "clavicle.S": (("Shoulder_L", H), ("Clavicle_L", H)), "arm.S": (("UpperArm_L", H),),
        "elbow.S": (("LowerArm_L", H), ("ForeArm_L", H)), "wrist.S": (("Hand_L", H),),
    }, _fingers({f: (f.capitalize() + "{n}_L",) for f in FINGERS}),
       _fingers({f: (("Little" if f == "pinky" else f.capitalize()) + "{n}_L",) for f in FINGERS},
                numbers=("Proximal", "Intermediate", "Distal"))),
    # Character Creator / iClone (CC3/CC4 FBX, the iClone CMU BVH conversion). The double hip:
    # CC_Base_Hip carries the root motion and the spine, CC_Base_Pelvis the legs, at one point.
    "cc": {
        "pelvis": (("CC_Base_Hip", H), ("CC_Base_Pelvis", H)),
        "upleg.S": (("CC_Base_L_Thigh", H),), "knee.S": (("CC_Base_L_Calf", H),),
        "ankle.S": (("CC_Base_L_Foot", H),), "toe.S": (("CC_Base_L_ToeBase", H),),
        "toe_end.S": (("CC_Base_L_ToeBase", T),),
        "spine_low": (("CC_Base_Waist", H),), "spine_mid": (("CC_Base_Spine01", H),),
        "spine_upper": (("CC_Base_Spine02", H),), "chest_top": (("CC_Base_NeckTwist01", H),),
        "neck_mid": (("CC_Base_NeckTwist02", H),),
        "head": (("CC_Base_Head", H),), "head_end": (("CC_Base_Head", T),),
        "clavicle.S": (("CC_Base_L_Clavicle", H),), "arm.S": (("CC_Base_L_Upperarm", H),),
        "elbow.S": (("CC_Base_L_Forearm", H),), "wrist.S": (("CC_Base_L_Hand", H),),
        **_fingers({"thumb": "CC_Base_L_Thumb{n}", "index": "CC_Base_L_Index{n}",
                    "middle": "CC_Base_L_Mid{n}", "ring": "CC_Base_L_Ring{n}",
                    "pinky": "CC_Base_L_Pinky{n}"}),
    },
}


# ---- lookups -------------------------------------------------------------------------------
NameIndex = dict[tuple[str, "str | None"], str]


def name_index(names) -> NameIndex:
    """{(core, side): bone} for bone names in parent-first order (the first one wins)."""
    index: NameIndex = {}
    for name in names:
        index.setdefault(split_side(name), name)
    return index


def lookup(preset: dict, landmark: str, index: NameIndex) -> tuple[str, bool] | None:
    """(bone, at_tail) that a preset puts on a landmark ("knee.L", "pelvis"), if the rig has it."""
    if landmark.endswith(".L") or landmark.endswith(".R"):
        refs, side = preset.get(landmark[:-2] + ".S", ()), landmark[-1]
    else:
        refs, side = preset.get(landmark, ()), None
    for name, at_tail in refs:
        core, ref_side = split_side(name)
        hit = index.get((core, side if ref_side is not None else None))
        if hit is not None:
            return hit, at_tail
    return None


def preset_landmarks(preset: dict) -> list[str]:
    """Every concrete landmark of a preset (sided ones for both sides)."""
    out = []
    for landmark in preset:
        if landmark.endswith(".S"):
            out += [landmark[:-2] + ".L", landmark[:-2] + ".R"]
        else:
            out.append(landmark)
    return out


def preset_score(preset: dict, index: NameIndex) -> int:
    """How many of a preset's landmarks the rig's bone names provide."""
    return sum(lookup(preset, lm, index) is not None for lm in preset_landmarks(preset))
