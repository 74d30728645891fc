"""Rigs and posed model skeletons built in code for the retargeting tests (no Blender).

Everything is in armature space: Z-up, the character faces -Y with its left on +X (Blender's
convention); model rest offsets are given Y-up (model space) and converted with `zup`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model_core.rig.rest import FingerChain, RigRest
from model_core.skeleton import CMU_REST_OFFSETS_M, Skeleton

CMU_UNIT = 0.0564  # metres per CMU BVH unit

# Rest offsets of the 31 cmu preset joints (CMU units, Y-up): the preset's own table.
CMU_OFFSETS = {name: tuple(off / CMU_UNIT) for name, off in CMU_REST_OFFSETS_M.items()}
# End-site offsets of the leaf bones (for tails), CMU units, Y-up.
CMU_END_SITES = {"Head": (0.03358, 1.61266, -0.08543), "LeftToeBase": (0, 0, 1.02054),
                 "RightToeBase": (0, 0, 1.11821)}


def zup(v) -> np.ndarray:
    """Model space (Y-up, faces +Z) -> armature space (Z-up, faces -Y)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) -> rotation matrices (..., 3, 3) (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64)
    ang = np.linalg.norm(v, axis=-1)[..., None, None]
    k = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)
    kx = np.zeros(v.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2], kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    kx = kx - np.swapaxes(kx, -1, -2)
    return np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx


def fk(parents, offsets: np.ndarray, local: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """Joint positions (N, J, 3) from local rotations (N, J, 3, 3) and rest offsets (J, 3)."""
    n, j = local.shape[:2]
    glob = np.empty_like(local)
    pos = np.empty((n, j, 3))
    glob[:, 0], pos[:, 0] = local[:, 0], root_pos
    for c in range(1, j):
        p = parents[c]
        glob[:, c] = glob[:, p] @ local[:, c]
        pos[:, c] = pos[:, p] + glob[:, p] @ offsets[c]
    return pos


def cmu_offsets(skel: Skeleton) -> np.ndarray:
    """(J, 3) armature-space (metres) rest offsets of the cmu preset joints."""
    return zup(np.array([CMU_OFFSETS[n] for n in skel.joint_names])) * CMU_UNIT


def rest_positions(skel: Skeleton, offsets: np.ndarray, local: dict | None = None) -> np.ndarray:
    """(J, 3) rest joint positions, optionally with some joints rotated ({name: rotvec})."""
    rots = np.tile(np.eye(3), (1, skel.num_joints, 1, 1))
    for name, rv in (local or {}).items():
        rots[0, skel.index(name)] = rotvec_matrix(np.asarray(rv, dtype=np.float64))
    return fk(skel.parents, offsets, rots, np.zeros((1, 3)))[0]


def random_poses(skel: Skeleton, offsets: np.ndarray, n: int, rng: np.random.Generator,
                 spread: float = 0.5, smooth: bool = False) -> np.ndarray:
    """(N, J, 3) armature-space joints of the model skeleton in random poses."""
    j = skel.num_joints
    if smooth:  # sinusoids per joint and axis, plus two full turns of the root about +Z
        t = np.linspace(0.0, 1.0, n)[:, None, None]
        freq = rng.uniform(0.5, 3.0, size=(1, j, 3))
        phase = rng.uniform(0, 2 * np.pi, size=(1, j, 3))
        rv = spread * np.sin(2 * np.pi * freq * t + phase)
        yaw = rotvec_matrix(np.array([0.0, 0.0, 1.0]) * 4 * np.pi * t[:, 0])
        root_pos = np.stack([np.cos(3 * t[:, 0, 0]), np.sin(2 * t[:, 0, 0]),
                             0.9 + 0.1 * np.sin(7 * t[:, 0, 0])], axis=-1)
    else:
        rv = rng.normal(size=(n, j, 3)) * spread
        yaw = rotvec_matrix(np.array([0.0, 0.0, 1.0]) * rng.uniform(-np.pi, np.pi, (n, 1)))
        root_pos = rng.normal(size=(n, 3)) * (1.0, 1.0, 0.1) + (0.0, 0.0, 0.95)
    # the CMU pelvis joints are zero-length stubs that place the hips: they barely turn
    stubs = [i for i, name in enumerate(skel.joint_names) if name in ("LHipJoint", "RHipJoint")]
    rv[:, stubs] *= 0.1
    local = rotvec_matrix(rv)
    local[:, 0] = yaw @ local[:, 0]
    return fk(skel.parents, offsets, local, root_pos)


@dataclass
class Rig:
    """A rig, its mapping onto the model skeleton and its finger chains."""

    rest: RigRest
    bone_joint: np.ndarray
    fingers: tuple[FingerChain, ...]
    index: dict  # bone name -> bone index

    def bone(self, name: str) -> int:
        return self.index[name]


def build_rig(spec, skel: Skeleton, rng: np.random.Generator | None, chains=()) -> Rig:
    """spec: [(bone, parent or None, head, tail, model joint or None)]; rolls random if rng."""
    names = [s[0] for s in spec]
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([-1 if s[1] is None else index[s[1]] for s in spec])
    heads = np.array([s[2] for s in spec], dtype=np.float64)
    tails = np.array([s[3] for s in spec], dtype=np.float64)
    rots = np.empty((len(spec), 3, 3))
    for i in range(len(spec)):
        y = (tails[i] - heads[i]) / np.linalg.norm(tails[i] - heads[i])
        ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(y, ref)
        x /= np.linalg.norm(x)
        if rng is not None:
            x = rotvec_matrix(y * rng.uniform(-np.pi, np.pi)) @ x
        rots[i] = np.stack([x, y, np.cross(x, y)], axis=1)
    bone_joint = np.array([-1 if s[4] is None else skel.index(s[4]) for s in spec])
    rest = RigRest(tuple(names), parents, heads, tails, rots)
    fingers = tuple(FingerChain(side, finger, tuple(index[b] for b in bones))
                    for side, finger, bones in chains)
    return Rig(rest, bone_joint, fingers, index)


CMU_TAIL_TO = {"Hips": "Spine", "LHipJoint": "LeftUpLeg", "RHipJoint": "RightUpLeg",
               "LowerBack": "Spine", "Spine1": "Neck1", "Neck": "Neck1",
               "LeftShoulder": "LeftArm", "RightShoulder": "RightArm",
               "LeftHand": "LeftHandIndex1", "RightHand": "RightHandIndex1",
               "LeftHandIndex1": "LeftHandIndex1End", "RightHandIndex1": "RightHandIndex1End"}
CMU_ENDS = ("LeftHandIndex1End", "RightHandIndex1End", "LThumbEnd", "RThumbEnd")


def cmu_rig(skel: Skeleton, rng: np.random.Generator | None, a_pose: float = 0.0) -> Rig:
    """The CMU BVH rig (one bone per joint, thumbs as one-bone chains), same proportions as
    the model; a_pose lowers both arms by that many radians (the arms stay rigid)."""
    offsets = cmu_offsets(skel)
    pos = rest_positions(skel, offsets, {"LeftArm": (0, a_pose, 0), "RightArm": (0, -a_pose, 0)})
    at = {n: pos[i] for i, n in enumerate(skel.joint_names)}
    ends = {n: at[n] + zup(v) * CMU_UNIT for n, v in CMU_END_SITES.items()}
    spec = []
    for i, name in enumerate(skel.joint_names):
        if name in CMU_ENDS:
            continue
        p = skel.parents[i]
        kids = [c for c in range(skel.num_joints) if skel.parents[c] == i]
        if name in CMU_TAIL_TO:
            tail = at[CMU_TAIL_TO[name]]
        elif name in ends:
            tail = ends[name]
        else:
            tail = at[skel.joint_names[kids[0]]]
        spec.append((name, None if p < 0 else skel.joint_names[p], at[name], tail, name))
    for side, short in (("Left", "L"), ("Right", "R")):
        spec.append((f"{short}Thumb", f"{side}Hand", at[f"{side}Hand"], at[f"{short}ThumbEnd"], None))
    chains = [("left", "thumb", ["LThumb"]), ("right", "thumb", ["RThumb"]),
              ("left", "index", ["LeftHandIndex1"]), ("right", "index", ["RightHandIndex1"])]
    return build_rig(spec, skel, rng, chains)


def mixamo_branch_rig(skel: Skeleton, rng: np.random.Generator | None, a_pose: float = 0.0) -> Rig:
    """The model's exact proportions with Mixamo's branching: the (unmapped) clavicles hang from
    an unmapped upper-spine bone "Spine2" that starts halfway up the model's Spine->Spine1
    segment, below the bone "Neck" mapped to the chest joint Spine1 (as mixamorig:Spine2 below
    mixamorig:Neck); the legs hang straight from the hips (no hip-joint stubs)."""
    offsets = cmu_offsets(skel)
    pos = rest_positions(skel, offsets, {"LeftArm": (0, a_pose, 0), "RightArm": (0, -a_pose, 0)})
    at = {n: pos[i] for i, n in enumerate(skel.joint_names)}
    ends = {n: at[n] + zup(v) * CMU_UNIT for n, v in CMU_END_SITES.items()}
    up = np.array([0.0, 0.0, 1.0])
    mid = 0.5 * (at["Spine"] + at["Spine1"])
    spec = [("Hips", None, at["Hips"], at["Spine"], "Hips"),
            ("Spine", "Hips", at["Spine"], mid, "Spine"),
            ("Spine2", "Spine", mid, at["Spine1"], None),
            ("Neck", "Spine2", at["Spine1"], at["Neck1"], "Spine1"),
            ("Neck1", "Neck", at["Neck1"], at["Head"], "Neck1"),
            ("Head", "Neck1", at["Head"], ends["Head"], "Head")]
    for side, s in (("Left", "L"), ("Right", "R")):
        clav = at["Spine1"] + 0.3 * (at[f"{side}Arm"] - at["Spine1"]) - 0.04 * up
        spec += [
            (f"{side}Shoulder", "Spine2", clav, at[f"{side}Arm"], None),
            (f"{side}Arm", f"{side}Shoulder", at[f"{side}Arm"], at[f"{side}ForeArm"], f"{side}Arm"),
            (f"{side}ForeArm", f"{side}Arm", at[f"{side}ForeArm"], at[f"{side}Hand"], f"{side}ForeArm"),
            (f"{side}Hand", f"{side}ForeArm", at[f"{side}Hand"], at[f"{side}HandIndex1"], f"{side}Hand"),
            (f"{side}HandIndex1", f"{side}Hand", at[f"{side}HandIndex1"],
             at[f"{side}HandIndex1End"], f"{side}HandIndex1"),
            (f"{s}Thumb", f"{side}Hand", at[f"{side}Hand"], at[f"{s}ThumbEnd"], None),
            (f"{side}UpLeg", "Hips", at[f"{side}UpLeg"], at[f"{side}Leg"], f"{side}UpLeg"),
            (f"{side}Leg", f"{side}UpLeg", at[f"{side}Leg"], at[f"{side}Foot"], f"{side}Leg"),
            (f"{side}Foot", f"{side}Leg", at[f"{side}Foot"], at[f"{side}ToeBase"], f"{side}Foot"),
            (f"{side}ToeBase", f"{side}Foot", at[f"{side}ToeBase"], ends[f"{side}ToeBase"],
             f"{side}ToeBase"),
        ]
    chains = [("left", "thumb", ["LThumb"]), ("right", "thumb", ["RThumb"]),
              ("left", "index", ["LeftHandIndex1"]), ("right", "index", ["RightHandIndex1"])]
    return build_rig(spec, skel, rng, chains)


def chest_twist_poses(skel: Skeleton, offsets: np.ndarray, n: int, rng: np.random.Generator,
                      degrees: float = 15.0, spread: float = 0.4, chest: str = "Spine1",
                      axis: str = "Spine1",
                      rigid=("LHipJoint", "RHipJoint", "LowerBack", "LeftShoulder", "RightShoulder"),
                      ) -> np.ndarray:
    """(N, J, 3) poses whose `chest` twists by +-`degrees` (alternating) about the rest offset
    of joint `axis` (cmu: Spine1's own segment, the spine below it) against its parent, every
    other joint turned at random (`spread` rad) except the `rigid` ones (cmu: the zero-length
    stubs), so that a rig with the model's proportions can reproduce every joint exactly."""
    j = skel.num_joints
    rv = rng.normal(size=(n, j, 3)) * spread
    for name in rigid:
        rv[:, skel.index(name)] = 0.0
    u = offsets[skel.index(axis)] / np.linalg.norm(offsets[skel.index(axis)])
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    rv[:, skel.index(chest)] = np.radians(degrees) * sign * u
    local = rotvec_matrix(rv)
    yaw = rotvec_matrix(np.array([0.0, 0.0, 1.0]) * rng.uniform(-np.pi, np.pi, (n, 1)))
    local[:, 0] = yaw @ local[:, 0]
    root_pos = rng.normal(size=(n, 3)) * (1.0, 1.0, 0.05) + (0.0, 0.0, 0.95)
    return fk(skel.parents, offsets, local, root_pos)

def _finger_spec(side: str, hand: str, wrist, index_dir, thumb_dir, scale: float, curl: float,
                 map_index: str | None, fingers=("thumb", "index", "middle", "ring", "pinky")):
    """Three-bone finger chains for a hand (curled by `curl` radians per bone)."""
    h = index_dir / np.linalg.norm(index_dir)
    f = thumb_dir - h * (thumb_dir @ h)
    f /= np.linalg.norm(f)
    palm = np.cross(h, f)  # perpendicular to the palm
    spec, chains = [], []
    for k, finger in enumerate(fingers):
        if finger == "thumb":
            base = wrist + 0.02 * scale * h + 0.02 * scale * f
            d = (h + 1.2 * f) / np.linalg.norm(h + 1.2 * f)
        else:
            base = wrist + 0.09 * scale * h - (k - 1) * 0.02 * scale * f
            d = h
        bones, parent, head = [], hand, base
        for i in range(3):
            if i:
                d = rotvec_matrix(palm * curl) @ d
            tail = head + d * 0.03 * scale
            name = f"{side}_{finger}_{i + 1}"
            joint = map_index if (finger == "index" and i == 0) else None
            spec.append((name, parent, head.copy(), tail.copy(), joint))
            bones.append(name)
            parent, head = name, tail
        chains.append((side, finger, bones))
    return spec, chains


def stylized_rig(skel: Skeleton, rng: np.random.Generator, clavicles_on: str = "Chest") -> Rig:
    """A Mixamo-like rig for the cmu model with other proportions and rest pose: longer legs,
    shorter arms, A-pose with bent elbows and knees, an unmapped root bone at the origin, an
    extra unmapped spine bone, clavicles away from the chest head, 3-bone finger chains.
    clavicles_on: their parent, "Chest" (mapped to Spine1) or "SpineMid" (unmapped, below)."""
    offsets = cmu_offsets(skel).copy()
    scale = {"LeftLeg": 1.15, "LeftFoot": 1.1, "RightLeg": 1.15, "RightFoot": 1.1,
             "LeftForeArm": 0.85, "LeftHand": 0.9, "RightForeArm": 0.85, "RightHand": 0.9,
             "Spine": 1.2, "Spine1": 1.1, "LeftArm": 1.2, "RightArm": 1.2, "Neck1": 0.9}
    for name, s in scale.items():
        offsets[skel.index(name)] *= s
    pos = rest_positions(skel, offsets, {
        "LeftArm": (0, 0.6, 0.1), "RightArm": (0, -0.6, -0.1),
        "LeftForeArm": (0, 0, -0.25), "RightForeArm": (0, 0, 0.25),  # elbows bent forward
        "LeftLeg": (0.12, 0, 0), "RightLeg": (0.12, 0, 0),  # knees bent
        "LeftHand": (0.3, 0, 0), "RightHand": (0.3, 0, 0)})
    at = {n: pos[i] for i, n in enumerate(skel.joint_names)}
    up = np.array([0.0, 0.0, 1.0])
    mid = 0.5 * (at["Spine"] + at["Spine1"])
    spec = [
        ("root", None, (0, 0, 0), (0, -0.3, 0), None),
        ("Hips", "root", at["Hips"], at["Hips"] + 0.6 * (at["Spine"] - at["Hips"]), "Hips"),
        ("Spine", "Hips", at["Spine"], mid, "Spine"),
        ("SpineMid", "Spine", mid, at["Spine1"], None),
        ("Chest", "SpineMid", at["Spine1"], at["Neck1"], "Spine1"),
        ("Neck", "Chest", at["Neck1"], at["Head"], "Neck1"),
        ("Head", "Neck", at["Head"], at["Head"] + 0.2 * up, "Head"),
    ]
    for side, s in (("Left", "L"), ("Right", "R")):
        clav = at["Spine1"] + 0.25 * (at[f"{side}Arm"] - at["Spine1"]) + 0.03 * up
        spec += [
            (f"{side}Shoulder", clavicles_on, clav, at[f"{side}Arm"], f"{side}Shoulder"),
            (f"{side}Arm", f"{side}Shoulder", at[f"{side}Arm"], at[f"{side}ForeArm"], f"{side}Arm"),
            (f"{side}ForeArm", f"{side}Arm", at[f"{side}ForeArm"], at[f"{side}Hand"], f"{side}ForeArm"),
            (f"{side}Hand", f"{side}ForeArm", at[f"{side}Hand"],
             at[f"{side}Hand"] + 0.5 * (at[f"{side}HandIndex1"] - at[f"{side}Hand"]), f"{side}Hand"),
            (f"{side}UpLeg", "Hips", at[f"{side}UpLeg"], at[f"{side}Leg"], f"{side}UpLeg"),
            (f"{side}Leg", f"{side}UpLeg", at[f"{side}Leg"], at[f"{side}Foot"], f"{side}Leg"),
            (f"{side}Foot", f"{side}Leg", at[f"{side}Foot"], at[f"{side}ToeBase"], f"{side}Foot"),
            (f"{side}ToeBase", f"{side}Foot", at[f"{side}ToeBase"],
             at[f"{side}ToeBase"] + (at[f"{side}ToeBase"] - at[f"{side}Foot"]) * 0.5, f"{side}ToeBase"),
        ]
    chains = []
    for side, s in (("Left", "L"), ("Right", "R")):
        wrist = at[f"{side}Hand"]
        fspec, fchains = _finger_spec(
            side.lower(), f"{side}Hand", wrist, at[f"{side}HandIndex1"] - wrist,
            at[f"{s}ThumbEnd"] - wrist, 1.1, 0.15,
            f"{side}HandIndex1" if side == "Left" else None)  # only the left index is mapped
        spec += fspec
        chains += fchains
    return build_rig(spec, skel, rng, chains)


# ---- remocap (per-finger joints), Y-up metres ------------------------------------------------
def remocap_offsets(skel: Skeleton) -> np.ndarray:
    """(J, 3) armature-space rest offsets for the remocap preset (a plausible human, metres)."""
    off = {"Hips": (0, 0, 0), "Spine": (0, 0.1, 0), "Spine1": (0, 0.1, -0.01),
           "Spine2": (0, 0.1, 0), "Spine3": (0, 0.1, 0.01), "Neck": (0, 0.06, 0),
           "Spine4": (0, 0.06, 0.01), "Head": (0, 0.1, 0.02), "HeadEnd": (0, 0.15, 0)}
    for sign, side in ((1, "Left"), (-1, "Right")):
        off.update({
            f"{side}Shoulder": (sign * 0.04, 0.08, 0), f"{side}Arm": (sign * 0.14, 0, 0),
            f"{side}ForeArm": (sign * 0.28, 0, 0), f"{side}Hand": (sign * 0.25, 0, 0),
            f"{side}UpLeg": (sign * 0.09, -0.06, 0), f"{side}Leg": (0.01 * sign, -0.42, 0),
            f"{side}Foot": (0, -0.41, -0.01), f"{side}ToeBase": (0, -0.06, 0.12),
            f"{side}ToeBaseEnd": (0, 0, 0.06), f"{side}HandWrist": (0, 0, 0),
            f"{side}HandThumb1": (sign * 0.03, -0.01, 0.03), f"{side}HandThumb3End": (sign * 0.04, 0, 0.04),
            f"{side}HandIndex1": (sign * 0.09, 0, 0.025), f"{side}HandIndex3End": (sign * 0.08, 0, 0),
            f"{side}HandMiddle1": (sign * 0.09, 0, 0.005), f"{side}HandMiddle3End": (sign * 0.085, 0, 0),
            f"{side}HandRing1": (sign * 0.085, 0, -0.015), f"{side}HandRing3End": (sign * 0.075, 0, 0),
            f"{side}HandPinky1": (sign * 0.08, 0, -0.035), f"{side}HandPinky3End": (sign * 0.06, 0, 0),
        })
    return zup(np.array([off[n] for n in skel.joint_names], dtype=np.float64))


def remocap_rig(skel: Skeleton, rng: np.random.Generator) -> Rig:
    """One bone per remocap body joint (no end sites) at 1.1x size, 3-bone finger chains."""
    offsets = remocap_offsets(skel) * 1.1
    pos = rest_positions(skel, offsets, {"LeftArm": (0, 0.5, 0), "RightArm": (0, -0.5, 0)})
    at = {n: pos[i] for i, n in enumerate(skel.joint_names)}
    skip = {"HeadEnd", "LeftToeBaseEnd", "RightToeBaseEnd"}
    tail_to = {"Hips": "Spine", "Spine3": "Spine4", "Head": "HeadEnd", "LeftToeBase": "LeftToeBaseEnd",
               "RightToeBase": "RightToeBaseEnd", "LeftHand": "LeftHandMiddle1",
               "RightHand": "RightHandMiddle1"}
    spec = []
    for i, name in enumerate(skel.body_names):
        if name in skip:
            continue
        j = skel.index(name)
        kids = [skel.joint_names[c] for c in range(skel.num_joints) if skel.parents[c] == j]
        tail = at[tail_to.get(name, kids[0] if kids else name)]
        p = skel.parents[j]
        spec.append((name, None if p < 0 else skel.joint_names[p], at[name], tail, name))
    chains = []
    for side in ("Left", "Right"):
        for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            a, b = at[f"{side}Hand{finger}1"], at[f"{side}Hand{finger}3End"]
            bones, parent = [], f"{side}Hand"
            for k in range(3):  # curled rest chain between the finger's first joint and its end
                h = a + (b - a) * k / 3 + np.array([0, 0, -0.004 * k])
                t = a + (b - a) * (k + 1) / 3 + np.array([0, 0, -0.004 * (k + 1)])
                name = f"{side}{finger}{k + 1}"
                spec.append((name, parent, h, t, None))
                bones.append(name)
                parent = name
            chains.append((side.lower(), finger.lower(), bones))
    return build_rig(spec, skel, rng, chains)


# ---- somof (13 body joints + synthesized pelvis, no hands), Y-up metres -----------------------
SOMOF_OFFSETS = {"Pelvis": (0, 0, 0), "LeftHip": (0.1, -0.05, 0), "RightHip": (-0.1, -0.05, 0),
                 "LeftKnee": (0.01, -0.42, 0.01), "RightKnee": (-0.01, -0.42, 0.01),
                 "LeftAnkle": (0, -0.42, -0.02), "RightAnkle": (0, -0.42, -0.02),
                 "Neck": (0, 0.5, -0.02), "LeftShoulder": (0.17, -0.02, 0),
                 "RightShoulder": (-0.17, -0.02, 0), "LeftElbow": (0.28, 0, 0),
                 "RightElbow": (-0.28, 0, 0), "LeftWrist": (0.25, 0, 0), "RightWrist": (-0.25, 0, 0)}


def somof_offsets(skel: Skeleton) -> np.ndarray:
    """(J, 3) armature-space rest offsets for the somof preset."""
    return zup(np.array([SOMOF_OFFSETS[n] for n in skel.joint_names], dtype=np.float64))


def somof_rig(skel: Skeleton, rng: np.random.Generator) -> Rig:
    """A plain game rig (hips, spine, neck, clavicles, limbs) mapped onto the somof joints."""
    pos = rest_positions(skel, somof_offsets(skel) * 0.9, {"LeftShoulder": (0, 0.6, 0),
                                                          "RightShoulder": (0, -0.6, 0)})
    at = {n: pos[i] for i, n in enumerate(skel.joint_names)}
    mid = 0.5 * (at["Pelvis"] + at["Neck"])
    spec = [("hips", None, at["Pelvis"], mid, "Pelvis"), ("spine", "hips", mid, at["Neck"], None),
            ("neck", "spine", at["Neck"], at["Neck"] + (0, 0, 0.1), "Neck")]
    for s, side in (("l", "Left"), ("r", "Right")):
        spec += [
            (f"clavicle_{s}", "neck", at["Neck"] + (0, 0, -0.02), at[f"{side}Shoulder"], None),
            (f"upperarm_{s}", f"clavicle_{s}", at[f"{side}Shoulder"], at[f"{side}Elbow"], f"{side}Shoulder"),
            (f"forearm_{s}", f"upperarm_{s}", at[f"{side}Elbow"], at[f"{side}Wrist"], f"{side}Elbow"),
            (f"hand_{s}", f"forearm_{s}", at[f"{side}Wrist"],
             at[f"{side}Wrist"] + 0.3 * (at[f"{side}Wrist"] - at[f"{side}Elbow"]), f"{side}Wrist"),
            (f"thigh_{s}", "hips", at[f"{side}Hip"], at[f"{side}Knee"], f"{side}Hip"),
            (f"calf_{s}", f"thigh_{s}", at[f"{side}Knee"], at[f"{side}Ankle"], f"{side}Knee"),
            (f"foot_{s}", f"calf_{s}", at[f"{side}Ankle"], at[f"{side}Ankle"] + (0, -0.12, -0.05),
             f"{side}Ankle"),
        ]
    return build_rig(spec, skel, rng)
