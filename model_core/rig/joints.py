"""Which landmark each model joint sits on, which joints are required, and what each one is."""
from __future__ import annotations

import re
from dataclasses import dataclass

from ..skeleton import Skeleton
from .naming import FINGERS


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
# Torso landmarks a rig may lack and that are placed well between their neighbours.
_FILLABLE_LANDMARKS = ("spine_", "chest_top", "neck", "hip_joint.", "clavicle.")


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


def is_fillable(spec: JointSpec) -> bool:
    """Whether a rig lacking this joint can have it placed between its mapped neighbours."""
    return spec.coincident or (spec.landmark is not None
                               and spec.landmark.startswith(_FILLABLE_LANDMARKS))


# ---- plain descriptions ---------------------------------------------------------------------
_BODY_WORDS = {
    "pelvis": "pelvis / hips (root)", "hip_joint": "{side} hip (pelvis side)",
    "upleg": "{side} hip joint (top of the thigh)", "knee": "{side} knee", "ankle": "{side} ankle",
    "toe": "{side} ball of the foot (toe base)", "toe_end": "{side} toe tip",
    "spine_base": "lower back", "spine_low": "lower spine", "spine_mid": "middle spine",
    "spine_upper": "upper spine", "chest_top": "upper chest / neck base",
    "neck": "neck base (on the upper chest)", "neck_mid": "upper neck", "head": "head (skull base)",
    "head_end": "top of the head", "clavicle": "{side} collarbone (inner end)",
    "arm": "{side} shoulder (top of the upper arm)", "elbow": "{side} elbow", "wrist": "{side} wrist",
    "finger_base": "{side} finger base on the wrist",
}
_PHALANX = {"1": "base (first knuckle)", "2": "middle joint", "3": "last joint", "_tip": "tip"}
# Joints that sit on no rig bone of their own (landmark None), by skeleton.
_NO_LANDMARK_WORDS = {
    ("remocap", "Spine3"): "upper chest (where the collarbones attach)",
    ("remocap", "Spine4"): "top of the spine (below the neck)",
    ("remocap", "LeftHandWrist"): "left wrist (copy for the hand)",
    ("remocap", "RightHandWrist"): "right wrist (copy for the hand)",
}


def landmark_description(landmark: str) -> str:
    """Plain words for a landmark, e.g. 'knee.L' -> 'left knee', 'index_tip.R' -> 'right index finger tip'."""
    side = ""
    if landmark[-2:] in (".L", ".R"):
        side = "left" if landmark[-1] == "L" else "right"
        landmark = landmark[:-2]
    if landmark in _BODY_WORDS:
        return _BODY_WORDS[landmark].format(side=side).strip()
    m = re.fullmatch(r"(thumb|index|middle|ring|pinky)(1|2|3|_tip)", landmark)
    if m:
        finger = "thumb" if m.group(1) == "thumb" else f"{m.group(1)} finger"
        return f"{side} {finger} {_PHALANX[m.group(2)]}".strip()
    return landmark.replace("_", " ")


def joint_description(skeleton: Skeleton, joint: str) -> str:
    """Plain words for a model joint, e.g. cmu 'Neck1' -> 'upper neck'."""
    skeleton.index(joint)  # KeyError naming the skeleton's joints
    spec = joint_specs(skeleton)[joint]
    if spec.landmark is not None:
        return landmark_description(spec.landmark)
    known = _NO_LANDMARK_WORDS.get((skeleton.name, joint))
    if known:
        return known
    words = re.sub(r"(?<=[a-z0-9])(?=[A-Z])|_", " ", joint).lower()
    return words
