"""Rig layouts as plain data, shared by the Blender tests (tests/blender/rigs.py builds them
as armatures) and the bpy-free mapping tests (as `RigHierarchy`s).

- `mixamo_layout`: `mixamorig:` names with full finger chains, centimetres, Y-up data facing +Z
  (an FBX import's armature space).
- `rigify_layout`: Rigify deform bones (`DEF-`, `.L/.R`), A-pose arms, twist segments, palm
  bones between hand and fingers, non-zero rolls; metres, Z-up, facing -Y.
- `renames`: Mixamo core names -> Unreal mannequin or SMPL-X names.
- `humanoid_layout`: the Mixamo proportions with `UpperArm_L`-style names and only the 19
  bones such a rig has (no clavicles, fingers or end bones).
In every layout the character's left is +X.
"""
from __future__ import annotations

import math

import numpy as np


def mixamo_layout() -> list[tuple[str, str | None, tuple, tuple]]:
    """(name, parent, head, tail) in centimetres, Y-up, facing +Z (FBX data space)."""
    P = "mixamorig:"
    spec = [("Hips", None, (0, 100, 0), (0, 110, 0.5)), ("Spine", "Hips", (0, 110, 0.5), (0, 122, 0.5)),
            ("Spine1", "Spine", (0, 122, 0.5), (0, 135, 0)), ("Spine2", "Spine1", (0, 135, 0), (0, 150, -1)),
            ("Neck", "Spine2", (0, 150, -1), (0, 160, 1)), ("Head", "Neck", (0, 160, 1), (0, 180, 2)),
            ("HeadTop_End", "Head", (0, 180, 2), (0, 186, 2))]
    for s, sx in (("Left", 1.0), ("Right", -1.0)):
        def x(p, sx=sx):
            return (p[0] * sx, p[1], p[2])
        hand = (70, 145, -2)
        spec += [
            (f"{s}Shoulder", "Spine2", x((6, 145, -1)), x((17, 145, -2))),
            (f"{s}Arm", f"{s}Shoulder", x((17, 145, -2)), x((45, 145, -3))),
            (f"{s}ForeArm", f"{s}Arm", x((45, 145, -3)), x(hand)),
            (f"{s}Hand", f"{s}ForeArm", x(hand), x((79, 145, 0))),
            (f"{s}UpLeg", "Hips", x((9, 95, 0)), x((9, 52, 0.5))),
            (f"{s}Leg", f"{s}UpLeg", x((9, 52, 0.5)), x((9, 9, -2))),
            (f"{s}Foot", f"{s}Leg", x((9, 9, -2)), x((9, 1, 10))),
            (f"{s}ToeBase", f"{s}Foot", x((9, 1, 10)), x((9, 1, 18))),
            (f"{s}Toe_End", f"{s}ToeBase", x((9, 1, 18)), x((9, 1, 21))),
        ]
        fingers = {"Thumb": ((73, 143, 3), (3.0, -1.0, 2.5), (2.6, 2.2, 2.0)),
                   "Index": ((79, 145, 2.5), (1, 0, 0), (4.5, 3.0, 2.5)),
                   "Middle": ((79.5, 145, 0.5), (1, 0, 0), (4.8, 3.2, 2.6)),
                   "Ring": ((79, 145, -1.5), (1, 0, -0.05), (4.3, 3.0, 2.5)),
                   "Pinky": ((78, 145, -3.5), (1, 0, -0.1), (3.5, 2.4, 2.2))}
        for finger, (base, direction, lengths) in fingers.items():
            d = np.array(direction, float) / np.linalg.norm(direction)
            p = np.array(base, float)
            parent = f"{s}Hand"
            for k, length in enumerate(list(lengths) + [2.0], 1):
                q = p + d * length
                name = f"{s}Hand{finger}{k}"
                spec.append((name, parent, x(tuple(p)), x(tuple(q))))
                parent, p = name, q
    return [(P + n, (P + par) if par else None, h, t) for n, par, h, t in spec]




def rigify_layout() -> list[tuple[str, str | None, tuple, tuple, float]]:
    """(name, parent, head, tail, roll) in metres, Z-up, facing -Y."""
    spine = [(0, 0.02, 1.00), (0, 0.02, 1.10), (0, 0.01, 1.22), (0, 0.02, 1.33), (0, 0.03, 1.46),
             (0, 0.01, 1.53), (0, 0.0, 1.59), (0, 0.01, 1.80)]
    spec = []
    parent = None
    for k in range(7):
        name = "DEF-spine" if k == 0 else f"DEF-spine.{k:03d}"
        spec.append((name, parent, spine[k], spine[k + 1], 0.0))
        parent = name
    for s, sx in (("L", 1.0), ("R", -1.0)):
        def x(p, sx=sx):
            return (p[0] * sx, p[1], p[2])
        r = sx  # mirrored rolls
        spec.append((f"DEF-pelvis.{s}", "DEF-spine", x((0, 0.02, 1.0)), x((0.12, -0.03, 1.08)), 0.3 * r))
        hip, knee, ankle = (0.10, 0.0, 0.96), (0.10, -0.025, 0.52), (0.10, 0.03, 0.08)
        mid_t = tuple((np.array(hip) + np.array(knee)) / 2)
        mid_s = tuple((np.array(knee) + np.array(ankle)) / 2)
        spec += [
            (f"DEF-thigh.{s}", "DEF-spine", x(hip), x(mid_t), 0.05 * r),
            (f"DEF-thigh.{s}.001", f"DEF-thigh.{s}", x(mid_t), x(knee), 0.05 * r),
            (f"DEF-shin.{s}", f"DEF-thigh.{s}.001", x(knee), x(mid_s), -0.1 * r),
            (f"DEF-shin.{s}.001", f"DEF-shin.{s}", x(mid_s), x(ankle), -0.1 * r),
            (f"DEF-foot.{s}", f"DEF-shin.{s}.001", x(ankle), x((0.10, -0.10, 0.02)), 0.2 * r),
            (f"DEF-toe.{s}", f"DEF-foot.{s}", x((0.10, -0.10, 0.02)), x((0.10, -0.17, 0.02)), 0.0),
        ]
        c45 = math.cos(math.radians(45.0))
        shoulder = (0.17, 0.03, 1.44)
        elbow = (0.17 + 0.28 * c45, 0.04, 1.44 - 0.28 * c45)
        wrist = (elbow[0] + 0.25 * c45, 0.03, elbow[2] - 0.25 * c45)
        mid_u = tuple((np.array(shoulder) + np.array(elbow)) / 2)
        mid_f = tuple((np.array(elbow) + np.array(wrist)) / 2)
        hand_dir = np.array([c45, 0.0, -c45])
        spec += [
            (f"DEF-shoulder.{s}", "DEF-spine.003", x((0.02, 0.0, 1.43)), x(shoulder), 0.8 * r),
            (f"DEF-upper_arm.{s}", f"DEF-shoulder.{s}", x(shoulder), x(mid_u), 1.2 * r),
            (f"DEF-upper_arm.{s}.001", f"DEF-upper_arm.{s}", x(mid_u), x(elbow), 1.2 * r),
            (f"DEF-forearm.{s}", f"DEF-upper_arm.{s}.001", x(elbow), x(mid_f), 1.0 * r),
            (f"DEF-forearm.{s}.001", f"DEF-forearm.{s}", x(mid_f), x(wrist), 1.0 * r),
            (f"DEF-hand.{s}", f"DEF-forearm.{s}.001", x(wrist), x(tuple(np.array(wrist) + hand_dir * 0.08)), 0.6 * r),
        ]
        # palm bones (hand -> finger bases), then three phalanges per finger
        side_dir = np.array([0.0, -1.0, 0.0])  # the palm's thumb side faces forward (-Y)
        w = np.array(wrist)
        fingers = (("thumb", -0.02, 0.035, (0.035, 0.03, 0.025)), ("f_index", -0.022, 0.09, (0.04, 0.025, 0.02)),
                   ("f_middle", -0.005, 0.095, (0.045, 0.028, 0.022)), ("f_ring", 0.012, 0.09, (0.04, 0.026, 0.02)),
                   ("f_pinky", 0.028, 0.08, (0.03, 0.02, 0.018)))
        for k, (finger, across, reach, lengths) in enumerate(fingers):
            base = w + hand_dir * reach + side_dir * across
            if finger == "thumb":
                parent, d = f"DEF-hand.{s}", (hand_dir * 0.6 + side_dir * 0.8)
            else:
                palm = f"DEF-palm.{k:02d}.{s}"
                spec.append((palm, f"DEF-hand.{s}", x(tuple(w + side_dir * across * 0.5)), x(tuple(base)), 0.4 * r))
                parent, d = palm, hand_dir
            d = d / np.linalg.norm(d)
            p = base
            for j, length in enumerate(lengths, 1):
                q = p + d * length
                name = f"DEF-{finger}.{j:02d}.{s}"
                spec.append((name, parent, x(tuple(p)), x(tuple(q)), 0.5 * r))
                parent, p = name, q
    return spec




def renames(convention: str) -> dict[str, str]:
    """Mixamo core name (after `mixamorig:`) -> the convention's name, left side written out."""
    if convention == "unreal":
        body = {"Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_02", "Spine2": "spine_03",
                "Neck": "neck_01", "Head": "head", "HeadTop_End": "head_end"}
        side = {"Shoulder": "clavicle_{s}", "Arm": "upperarm_{s}", "ForeArm": "lowerarm_{s}",
                "Hand": "hand_{s}", "UpLeg": "thigh_{s}", "Leg": "calf_{s}", "Foot": "foot_{s}",
                "ToeBase": "ball_{s}", "Toe_End": "ball_end_{s}"}
        finger = "{f}_0{k}_{s}"
    elif convention == "smplx":
        body = {"Hips": "pelvis", "Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3",
                "Neck": "neck", "Head": "head", "HeadTop_End": "head_end"}
        side = {"Shoulder": "{side}_collar", "Arm": "{side}_shoulder", "ForeArm": "{side}_elbow",
                "Hand": "{side}_wrist", "UpLeg": "{side}_hip", "Leg": "{side}_knee",
                "Foot": "{side}_ankle", "ToeBase": "{side}_foot",
                "Toe_End": "{side}_foot_end"}
        finger = "{side}_{f}{k}"
    else:
        raise ValueError(f"no renaming for {convention!r}")
    out = dict(body)
    for s, sidename in (("Left", "left"), ("Right", "right")):
        for core, fmt in side.items():
            out[s + core] = fmt.format(s=sidename[0], side=sidename)
        for f in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            for k in (1, 2, 3, 4):
                out[f"{s}Hand{f}{k}"] = finger.format(f=f.lower(), k=k, s=sidename[0], side=sidename)
    return out



HUMANOID_NAMES = {"Hips": "Hips", "Spine1": "Spine", "Spine2": "Chest", "Neck": "Neck", "Head": "Head"}
for _s in ("Left", "Right"):
    for _core, _name in (("Arm", "UpperArm"), ("ForeArm", "LowerArm"), ("Hand", "Hand"),
                         ("UpLeg", "UpperLeg"), ("Leg", "LowerLeg"), ("Foot", "Foot"),
                         ("ToeBase", "Toes")):
        HUMANOID_NAMES[_s + _core] = f"{_name}_{_s[0]}"


def humanoid_layout() -> list[tuple[str, str | None, tuple, tuple]]:
    """The Mixamo layout reduced to a 19-bone `UpperArm_L`-style rig (bones it lacks removed,
    their children re-parented, as deleting a bone in Blender does)."""
    layout = mixamo_layout()
    core = {n: n.split(":", 1)[1] for n, *_ in layout}
    parent_of = {n: p for n, p, *_ in layout}
    out = []
    for name, parent, head, tail in layout:
        if core[name] not in HUMANOID_NAMES:
            continue
        while parent is not None and core[parent] not in HUMANOID_NAMES:
            parent = parent_of[parent]
        out.append((HUMANOID_NAMES[core[name]], HUMANOID_NAMES[core[parent]] if parent else None,
                    head, tail))
    return out
