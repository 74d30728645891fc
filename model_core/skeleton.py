"""Skeletons the model speaks: joint names, parents, the body/hand split and named landmarks.

Model space is Y-up, metres, characters face +Z in their rest pose and have their left
side on +X (the BVH convention). Every array of joint positions in `model_core` is ordered
as `Skeleton.joint_names`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree with the landmarks ReMoS needs (wrists, arms, feet, hips, shoulders)."""

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    hand_left: tuple[str, ...]
    hand_right: tuple[str, ...]
    left_wrist: str
    right_wrist: str
    left_arm: tuple[str, ...]
    right_arm: tuple[str, ...]
    feet: tuple[str, ...]
    root: str
    left_hip: str
    right_hip: str
    left_shoulder: str
    right_shoulder: str
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.joint_names) != len(self.parents):
            raise ValueError(
                f"skeleton {self.name!r}: {len(self.joint_names)} joint names but "
                f"{len(self.parents)} parents"
            )
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"skeleton {self.name!r}: joint names are not unique")
        for j, p in enumerate(self.parents):
            if not (p == -1 and j == 0) and not (0 <= p < j):
                raise ValueError(
                    f"skeleton {self.name!r}: joint {self.joint_names[j]!r} has parent {p}; "
                    "joints must be ordered parents first with the root at index 0"
                )
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.joint_names)})
        named = (
            list(self.hand_left) + list(self.hand_right) + list(self.left_arm)
            + list(self.right_arm) + list(self.feet)
            + [self.left_wrist, self.right_wrist, self.root, self.left_hip, self.right_hip,
               self.left_shoulder, self.right_shoulder]
        )
        missing = sorted({n for n in named if n not in self._index})
        if missing:
            raise ValueError(f"skeleton {self.name!r}: landmarks name unknown joints {missing}")
        if len(self.hand_left) != len(self.hand_right):
            raise ValueError(f"skeleton {self.name!r}: left and right hands differ in size")
        if self.root != self.joint_names[0]:
            raise ValueError(f"skeleton {self.name!r}: the root must be the first joint")
        for wrist in (self.left_wrist, self.right_wrist):
            if wrist not in self.body_names:
                raise ValueError(f"skeleton {self.name!r}: wrist {wrist!r} must be a body joint")

    # ---- lookups -------------------------------------------------------------------------
    def index(self, name: str) -> int:
        """Index of a joint by name, with an error that lists the known names."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"skeleton {self.name!r} has no joint {name!r}; "
                           f"joints are {list(self.joint_names)}") from None

    def indices(self, names) -> np.ndarray:
        """Indices of several joints by name."""
        return np.array([self.index(n) for n in names], dtype=np.int64)

    @property
    def num_joints(self) -> int:
        """All joints (body + hands)."""
        return len(self.joint_names)

    @cached_property
    def hand_names(self) -> tuple[str, ...]:
        """Hand joints, left hand first."""
        return tuple(self.hand_left) + tuple(self.hand_right)

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        """Every joint that is not a hand joint, in skeleton order."""
        hands = set(self.hand_left) | set(self.hand_right)
        return tuple(n for n in self.joint_names if n not in hands)

    @cached_property
    def body_indices(self) -> np.ndarray:
        """Indices of the body joints in the full joint array."""
        return self.indices(self.body_names)

    @cached_property
    def hand_indices(self) -> np.ndarray:
        """Indices of the hand joints (left, then right) in the full joint array."""
        return self.indices(self.hand_names)

    @property
    def num_body(self) -> int:
        """J_B in the paper."""
        return len(self.body_names)

    @property
    def num_hand(self) -> int:
        """J_H in the paper (both hands)."""
        return len(self.hand_names)

    @cached_property
    def hand_wrist_in_body(self) -> np.ndarray:
        """For each hand joint, the index (within the body array) of its own wrist."""
        lw = self.body_names.index(self.left_wrist)
        rw = self.body_names.index(self.right_wrist)
        return np.array([lw] * len(self.hand_left) + [rw] * len(self.hand_right), dtype=np.int64)

    @cached_property
    def wrists_in_body(self) -> np.ndarray:
        """(left, right) wrist indices within the body array."""
        return np.array([self.body_names.index(self.left_wrist),
                         self.body_names.index(self.right_wrist)], dtype=np.int64)

    @cached_property
    def arms_in_body(self) -> np.ndarray:
        """(2, A) indices within the body array of the left and right arm joints."""
        return np.array([[self.body_names.index(n) for n in self.left_arm],
                         [self.body_names.index(n) for n in self.right_arm]], dtype=np.int64)

    @cached_property
    def body_root(self) -> int:
        """Index of the root joint within the body array."""
        return self.body_names.index(self.root)

    @cached_property
    def feet_in_body(self) -> np.ndarray:
        """Indices within the body array of the foot joints used for contact."""
        return np.array([self.body_names.index(n) for n in self.feet], dtype=np.int64)

    def _bones_within(self, names: tuple[str, ...]) -> np.ndarray:
        """(child, parent) pairs inside a joint subset, nearest ancestor within the subset."""
        local = {n: i for i, n in enumerate(names)}
        pairs = []
        for child in names:
            p = self.parents[self.index(child)]
            while p >= 0 and self.joint_names[p] not in local:
                p = self.parents[p]
            if p >= 0:
                pairs.append((local[child], local[self.joint_names[p]]))
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    @cached_property
    def body_bones(self) -> np.ndarray:
        """(B, 2) child/parent index pairs within the body array (for bone-length terms)."""
        return self._bones_within(self.body_names)

    @cached_property
    def hand_bones(self) -> np.ndarray:
        """(B, 2) child/parent pairs within the hand array (hand joints only)."""
        return self._bones_within(self.hand_names)

    def descends(self, joint: int, ancestor: int) -> bool:
        """Whether `joint` lies below `ancestor` in the tree (not the joint itself)."""
        p = self.parents[joint]
        while p >= 0:
            if p == ancestor:
                return True
            p = self.parents[p]
        return False

    @cached_property
    def mirror_permutation(self) -> np.ndarray:
        """Index map that swaps left and right joints (for mirroring augmentation)."""
        perm = []
        for n in self.joint_names:
            perm.append(self.index(_mirror_name(n)) if _mirror_name(n) in self._index else
                        self.index(n))
        return np.array(perm, dtype=np.int64)

    def describe(self) -> dict:
        """A plain-data description (stored in checkpoints and npz files)."""
        return {
            "name": self.name, "joint_names": list(self.joint_names),
            "parents": list(self.parents), "hand_left": list(self.hand_left),
            "hand_right": list(self.hand_right), "left_wrist": self.left_wrist,
            "right_wrist": self.right_wrist, "left_arm": list(self.left_arm),
            "right_arm": list(self.right_arm), "feet": list(self.feet), "root": self.root,
            "left_hip": self.left_hip, "right_hip": self.right_hip,
            "left_shoulder": self.left_shoulder, "right_shoulder": self.right_shoulder,
        }

    @classmethod
    def from_description(cls, desc: dict) -> "Skeleton":
        """Inverse of `describe`."""
        d = dict(desc)
        for key in ("joint_names", "parents", "hand_left", "hand_right", "left_arm",
                    "right_arm", "feet"):
            d[key] = tuple(d[key])
        return cls(**d)


_SIDE_PAIRS = (("Left", "Right"), ("L", "R"))


def _mirror_name(name: str) -> str:
    for a, b in _SIDE_PAIRS:
        if name.startswith(a):
            return b + name[len(a):]
        if name.startswith(b):
            return a + name[len(b):]
    return name


def _tree(spec: list[tuple[str, str | None]]) -> tuple[tuple[str, ...], tuple[int, ...]]:
    names = tuple(n for n, _ in spec)
    idx = {n: i for i, n in enumerate(names)}
    parents = tuple(-1 if p is None else idx[p] for _, p in spec)
    return names, parents


def _cmu() -> Skeleton:
    # The 31-joint CMU BVH conversion. Its LeftFingerBase and LThumb sit exactly on the wrist
    # (zero offsets), so they carry no position; the hand joints are the ones that move with
    # the fingers: the index base, the index tip and the thumb tip (BVH end sites).
    spec = [
        ("Hips", None),
        ("LHipJoint", "Hips"), ("LeftUpLeg", "LHipJoint"), ("LeftLeg", "LeftUpLeg"),
        ("LeftFoot", "LeftLeg"), ("LeftToeBase", "LeftFoot"),
        ("RHipJoint", "Hips"), ("RightUpLeg", "RHipJoint"), ("RightLeg", "RightUpLeg"),
        ("RightFoot", "RightLeg"), ("RightToeBase", "RightFoot"),
        ("LowerBack", "Hips"), ("Spine", "LowerBack"), ("Spine1", "Spine"),
        ("Neck", "Spine1"), ("Neck1", "Neck"), ("Head", "Neck1"),
        ("LeftShoulder", "Spine1"), ("LeftArm", "LeftShoulder"), ("LeftForeArm", "LeftArm"),
        ("LeftHand", "LeftForeArm"),
        ("LeftHandIndex1", "LeftHand"), ("LeftHandIndex1End", "LeftHandIndex1"),
        ("LThumbEnd", "LeftHand"),
        ("RightShoulder", "Spine1"), ("RightArm", "RightShoulder"),
        ("RightForeArm", "RightArm"), ("RightHand", "RightForeArm"),
        ("RightHandIndex1", "RightHand"), ("RightHandIndex1End", "RightHandIndex1"),
        ("RThumbEnd", "RightHand"),
    ]
    names, parents = _tree(spec)
    return Skeleton(
        name="cmu", joint_names=names, parents=parents,
        hand_left=("LeftHandIndex1", "LeftHandIndex1End", "LThumbEnd"),
        hand_right=("RightHandIndex1", "RightHandIndex1End", "RThumbEnd"),
        left_wrist="LeftHand", right_wrist="RightHand",
        left_arm=("LeftArm", "LeftForeArm", "LeftHand"),
        right_arm=("RightArm", "RightForeArm", "RightHand"),
        feet=("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"),
        root="Hips", left_hip="LeftUpLeg", right_hip="RightUpLeg",
        left_shoulder="LeftArm", right_shoulder="RightArm",
    )


FINGERS = ("thumb", "index", "middle", "ring", "pinky")  # the one list of finger names
REMOCAP_FINGER_ORDER = ("Pinky", "Ring", "Middle", "Index", "Thumb")  # the release's hand order


def _remocap() -> Skeleton:
    # ReMoCap (Captury), as the released ReMoS networks order it (official_compat SPEC §4): the
    # 27 body joints in the release's `body_only` order (names as our BVH reader calls the
    # end sites), then per hand (right first) the wrist and each finger's first joint and
    # end site, pinky to thumb (11 per hand). The wrist is shared, so it appears once, in the
    # body; each hand array starts with a duplicate wrist slot ("RightHandWrist") that the
    # loaders fill with the wrist position.
    body = [
        ("Hips", None),
        ("RightUpLeg", "Hips"), ("RightLeg", "RightUpLeg"), ("RightFoot", "RightLeg"),
        ("RightToeBase", "RightFoot"), ("RightToeBaseEnd", "RightToeBase"),
        ("LeftUpLeg", "Hips"), ("LeftLeg", "LeftUpLeg"), ("LeftFoot", "LeftLeg"),
        ("LeftToeBase", "LeftFoot"), ("LeftToeBaseEnd", "LeftToeBase"),
        ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Spine3", "Spine2"),
        ("RightShoulder", "Spine3"), ("RightArm", "RightShoulder"),
        ("RightForeArm", "RightArm"), ("RightHand", "RightForeArm"),
        ("LeftShoulder", "Spine3"), ("LeftArm", "LeftShoulder"), ("LeftForeArm", "LeftArm"),
        ("LeftHand", "LeftForeArm"),
        ("Spine4", "Spine3"), ("Neck", "Spine4"), ("Head", "Neck"), ("HeadEnd", "Head"),
    ]
    spec = list(body)
    hands = {}
    for side in ("Right", "Left"):
        names = [f"{side}HandWrist"]
        spec.append((f"{side}HandWrist", f"{side}Hand"))
        for finger in REMOCAP_FINGER_ORDER:
            first, end = f"{side}Hand{finger}1", f"{side}Hand{finger}3End"
            spec += [(first, f"{side}HandWrist"), (end, first)]
            names += [first, end]
        hands[side] = tuple(names)
    names, parents = _tree(spec)
    return Skeleton(
        name="remocap", joint_names=names, parents=parents,
        hand_left=hands["Left"], hand_right=hands["Right"],
        left_wrist="LeftHand", right_wrist="RightHand",
        left_arm=("LeftArm", "LeftForeArm", "LeftHand"),
        right_arm=("RightArm", "RightForeArm", "RightHand"),
        feet=("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"),
        root="Hips", left_hip="LeftUpLeg", right_hip="RightUpLeg",
        left_shoulder="LeftArm", right_shoulder="RightArm",
    )


def _somof() -> Skeleton:
    # 3DPW/SoMoF 13 joints, body only. No hand joints: the hand stage is skipped.
    spec = [
        ("Pelvis", None), ("LeftHip", "Pelvis"), ("RightHip", "Pelvis"),
        ("LeftKnee", "LeftHip"), ("RightKnee", "RightHip"),
        ("LeftAnkle", "LeftKnee"), ("RightAnkle", "RightKnee"),
        ("Neck", "Pelvis"), ("LeftShoulder", "Neck"), ("RightShoulder", "Neck"),
        ("LeftElbow", "LeftShoulder"), ("RightElbow", "RightShoulder"),
        ("LeftWrist", "LeftElbow"), ("RightWrist", "RightElbow"),
    ]
    names, parents = _tree(spec)
    return Skeleton(
        name="somof", joint_names=names, parents=parents, hand_left=(), hand_right=(),
        left_wrist="LeftWrist", right_wrist="RightWrist",
        left_arm=("LeftShoulder", "LeftElbow", "LeftWrist"),
        right_arm=("RightShoulder", "RightElbow", "RightWrist"),
        feet=("LeftAnkle", "RightAnkle"), root="Pelvis", left_hip="LeftHip",
        right_hip="RightHip", left_shoulder="LeftShoulder", right_shoulder="RightShoulder",
    )


PRESETS = {"cmu": _cmu, "remocap": _remocap, "somof": _somof}


def preset(name: str) -> Skeleton:
    """A named skeleton preset: 'cmu', 'remocap' or 'somof'."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown skeleton preset {name!r}; choose one of {sorted(PRESETS)}") from None


CMU_UNIT_M = 0.0564  # metres per CMU BVH unit (ASF "length 0.45": 1/0.45 in)

# The CMU BVH hierarchy (trial 18_01's file): joint -> (parent, offset), end sites apart;
# Y-up, facing +Z, CMU units. Rigs and procedural motion are built from it without the data files.
CMU_BVH_OFFSETS = {
    "Hips": (None, (0, 0, 0)), "LHipJoint": ("Hips", (0, 0, 0)),
    "LeftUpLeg": ("LHipJoint", (1.37959, -1.78713, 0.86582)),
    "LeftLeg": ("LeftUpLeg", (2.54611, -6.99539, 0)),
    "LeftFoot": ("LeftLeg", (2.59951, -7.14211, 0)),
    "LeftToeBase": ("LeftFoot", (0.18493, -0.50810, 1.96120)),
    "RHipJoint": ("Hips", (0, 0, 0)),
    "RightUpLeg": ("RHipJoint", (-1.33564, -1.78713, 0.86582)),
    "RightLeg": ("RightUpLeg", (-2.52705, -6.94302, 0)),
    "RightFoot": ("RightLeg", (-2.55964, -7.03257, 0)),
    "RightToeBase": ("RightFoot", (-0.25804, -0.70896, 2.12109)),
    "LowerBack": ("Hips", (0, 0, 0)), "Spine": ("LowerBack", (-0.02031, 2.24248, -0.18900)),
    "Spine1": ("Spine", (0.08342, 2.24689, -0.03799)), "Neck": ("Spine1", (0, 0, 0)),
    "Neck1": ("Neck", (-0.11607, 1.55844, 0.24628)), "Head": ("Neck1", (0.06877, 1.60174, -0.17013)),
    "LeftShoulder": ("Spine1", (0, 0, 0)), "LeftArm": ("LeftShoulder", (3.47537, 0.55866, -0.72348)),
    "LeftForeArm": ("LeftArm", (5.38154, 0, 0)), "LeftHand": ("LeftForeArm", (3.33312, 0, 0)),
    "LeftFingerBase": ("LeftHand", (0, 0, 0)), "LeftHandIndex1": ("LeftFingerBase", (0.71079, 0, 0)),
    "LThumb": ("LeftHand", (0, 0, 0)),
    "RightShoulder": ("Spine1", (0, 0, 0)), "RightArm": ("RightShoulder", (-3.27844, 0.90739, -0.35708)),
    "RightForeArm": ("RightArm", (-5.16954, 0, 0)), "RightHand": ("RightForeArm", (-3.38287, 0, 0)),
    "RightFingerBase": ("RightHand", (0, 0, 0)),
    "RightHandIndex1": ("RightFingerBase", (-0.81797, 0, 0)), "RThumb": ("RightHand", (0, 0, 0)),
}
CMU_BVH_END_SITES = {
    "LeftToeBase": (0, 0, 1.02054), "RightToeBase": (0, 0, 1.11821), "Head": (0.03358, 1.61266, -0.08543),
    "LeftHandIndex1": (0.57306, 0, 0), "LThumb": (0.58181, 0, 0.58181),
    "RightHandIndex1": (-0.65947, 0, 0), "RThumb": (-0.66953, 0, 0.66953),
}




def _cmu_rest_offsets() -> dict[str, np.ndarray]:
    """The `cmu` preset's joints relative to their preset parents (metres): the BVH hierarchy's
    rest positions, end sites named `<joint>End` as the BVH reader names them."""
    pos: dict[str, np.ndarray] = {}
    for joint, (parent, off) in CMU_BVH_OFFSETS.items():
        pos[joint] = np.array(off, dtype=np.float64) + (pos[parent] if parent else 0.0)
    for joint, off in CMU_BVH_END_SITES.items():
        pos[f"{joint}End"] = pos[joint] + np.array(off, dtype=np.float64)
    skel = _cmu()
    return {name: (pos[name] - (pos[skel.joint_names[p]] if p >= 0 else 0.0)) * CMU_UNIT_M
            for name, p in zip(skel.joint_names, skel.parents)}


# Rest offsets of the `cmu` preset, joint relative to its parent in the preset's tree, model space
# (Y-up, facing +Z), metres.
CMU_REST_OFFSETS_M = _cmu_rest_offsets()


def rest_positions(skeleton: Skeleton, offsets: dict[str, np.ndarray]) -> np.ndarray:
    """(J, 3) rest joint positions from per-joint parent offsets (root at the origin)."""
    pos = np.zeros((skeleton.num_joints, 3))
    for j, name in enumerate(skeleton.joint_names):
        p = skeleton.parents[j]
        pos[j] = offsets[name] + (pos[p] if p >= 0 else 0.0)
    return pos
