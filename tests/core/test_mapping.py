"""Rig mapping without Blender: naming presets, the structural matcher (renamed b00.. rigs,
shuffled sibling order, turned rigs, helper bones), left/right by geometry, joint fill-in,
required-joint rules, descriptions and mapping files. Rigs: the real CMU and iClone (CC_Base)
BVH hierarchies from ../shared, the retarget tests' CMU rig and the Blender tests' layouts."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import retarget_rigs
import rig_layouts
from model_core.motion.bvh import read_bvh
from model_core.rig.mapping import (
    PRESETS, STRUCTURE, MappingError, RigHierarchy, detect_preset, fill_missing_joints,
    joint_description, joints_from_bones, load_mapping_file, mapping_status, match_structure,
    require_complete, resolve_mapping, rig_from_bvh,
)
from model_core.skeleton import preset

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "data"
CMU_BVH = SHARED / "cmu_pairs" / "18_01-19_01" / "a.bvh"
CC_BVH = SHARED / "cmu_single" / "bvh"
CMU, REMOCAP, SOMOF = preset("cmu"), preset("remocap"), preset("somof")
SKELETONS = (CMU, REMOCAP, SOMOF)


# ---- rigs -----------------------------------------------------------------------------------
def from_layout(layout, rename=lambda n: n) -> RigHierarchy:
    names = [rename(row[0]) for row in layout]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[rename(row[1])] if row[1] else -1 for row in layout]
    return RigHierarchy(tuple(names), tuple(parents), np.array([r[2] for r in layout], float),
                        np.array([r[3] for r in layout], float))


def renamed_mixamo(convention: str) -> RigHierarchy:
    table = rig_layouts.renames(convention)
    core = lambda n: n.split(":", 1)[1]  # noqa: E731
    return from_layout(rig_layouts.mixamo_layout(), lambda n: table.get(core(n), core(n)))


def bvh_rig(path: Path, frame: int | None = None) -> RigHierarchy:
    if not path.exists():
        pytest.skip(f"{path} not found (../shared/data is absent in a fresh clone)")
    return rig_from_bvh(read_bvh(path), frame)


def retarget_cmu_rig() -> RigHierarchy:
    rest = retarget_rigs.cmu_rig(CMU, None).rest
    return RigHierarchy(rest.bone_names, tuple(int(p) for p in rest.parents), rest.heads, rest.tails)


# name -> (builder, the naming preset it follows); every rig has its left on +X
RIGS = {
    "cmu_bvh_file": (lambda: bvh_rig(CMU_BVH), "cmu_bvh"),
    "cmu_rig": (retarget_cmu_rig, "cmu_bvh"),
    "mixamo": (lambda: from_layout(rig_layouts.mixamo_layout()), "mixamo"),
    "rigify": (lambda: from_layout(rig_layouts.rigify_layout()), "rigify"),
    "unreal": (lambda: renamed_mixamo("unreal"), "unreal"),
    "smplx": (lambda: renamed_mixamo("smplx"), "smplx"),
    "humanoid": (lambda: from_layout(rig_layouts.humanoid_layout()), "humanoid"),
    # the iClone conversion's OFFSETs are no rest pose (its legs point up): read frame 0
    "cc_bvh": (lambda: bvh_rig(CC_BVH / "001_01.bvh", 0), "cc"),
    "cc_bvh_other_order": (lambda: bvh_rig(CC_BVH / "002_01.bvh", 0), "cc"),
}
EXPECTED = {  # a few joints per rig, by name
    "cmu_bvh_file": {"Hips": "Hips", "LHipJoint": "LHipJoint", "LeftHandIndex1End": "LeftHandIndex1End",
                     "LThumbEnd": "LThumbEnd", "Neck1": "Neck1"},
    "humanoid": {"Hips": "Hips", "Spine": "Spine", "Spine1": "Neck", "Head": "Head",
                 "LeftArm": "UpperArm_L", "RightForeArm": "LowerArm_R", "LeftHand": "Hand_L",
                 "LeftUpLeg": "UpperLeg_L", "RightLeg": "LowerLeg_R", "LeftToeBase": "Toes_L"},
    "cc_bvh": {"Hips": "CC_Base_Hip", "LeftUpLeg": "CC_Base_L_Thigh", "RightFoot": "CC_Base_R_Foot",
               "Spine": "CC_Base_Spine01", "Spine1": "CC_Base_NeckTwist01", "Neck1": "CC_Base_NeckTwist02",
               "Head": "CC_Base_Head", "LeftShoulder": "CC_Base_L_Clavicle",
               "LeftArm": "CC_Base_L_Upperarm", "RightHand": "CC_Base_R_Hand",
               "LeftHandIndex1": "CC_Base_L_Index1"},  # its end sites have zero offsets: no tips
}


def point(rig: RigHierarchy, mapping, joint: str) -> np.ndarray:
    i = rig.index(mapping.joint_to_bone[joint])
    return rig.tails[i] if joint in mapping.tail_joints else rig.heads[i]


def true_left(rig: RigHierarchy) -> np.ndarray:
    """The character's left, up x forward, from its named toes and head (the names' mapping)."""
    m = resolve_mapping(rig, CMU)
    at = {j: point(rig, m, j) for j in ("Head", "LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")}
    feet = 0.5 * (at["LeftFoot"] + at["RightFoot"])
    up = at["Head"] - feet
    forward = 0.5 * (at["LeftToeBase"] + at["RightToeBase"]) - feet
    left = np.cross(up, forward)
    return left / np.linalg.norm(left)


def check_sides(rig: RigHierarchy, mapping, skeleton, left: np.ndarray) -> None:
    """Left joints lie on the character's left of the pelvis, right joints on its right."""
    root = point(rig, mapping, skeleton.root)
    tol = 0.03 * rig.height()  # the hip stubs sit on the pelvis; walking feet cross the middle
    for joint in mapping.joint_to_bone:
        side = "L" if joint.startswith(("Left", "L")) else "R" if joint.startswith(("Right", "R")) else None
        x = float((point(rig, mapping, joint) - root) @ left)
        if side is None or joint == "LowerBack" or abs(x) < tol:
            continue
        assert (x > 0) == (side == "L"), (joint, mapping.joint_to_bone[joint], x)


def anonymous(rig: RigHierarchy, seed: int) -> tuple[RigHierarchy, dict[str, str]]:
    """The rig with bones renamed b00, b01, ... in a parent-first order with shuffled siblings."""
    rng = np.random.default_rng(seed)
    order: list[int] = []

    def visit(i: int) -> None:
        order.append(i)
        for c in rng.permutation(list(rig.children(i))):
            visit(int(c))

    for root in rng.permutation([i for i, p in enumerate(rig.parents) if p < 0]):
        visit(int(root))
    new = {old: k for k, old in enumerate(order)}
    names = tuple(f"b{k:02d}" for k in range(len(order)))
    parents = tuple(new[rig.parents[o]] if rig.parents[o] >= 0 else -1 for o in order)
    tails = None if rig.tails is None else rig.tails[order]
    deform = None if rig.deform is None else tuple(rig.deform[o] for o in order)
    return (RigHierarchy(names, parents, rig.heads[order], tails, deform),
            {rig.names[o]: names[new[o]] for o in order})


def turned(rig: RigHierarchy, axis, degrees: float) -> RigHierarchy:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(degrees)
    rot = np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k
    tails = None if rig.tails is None else rig.tails @ rot.T
    return RigHierarchy(rig.names, rig.parents, rig.heads @ rot.T, tails)


def same_points(rig_a, map_a, rig_b, map_b, skeleton, skip=()) -> None:
    """Both mappings place every joint mapped by `map_a` on the same rest point."""
    for joint in map_a.joint_to_bone:
        if joint in skip:
            continue
        assert joint in map_b.joint_to_bone, (joint, map_a.joint_to_bone[joint])
        np.testing.assert_allclose(point(rig_b, map_b, joint), point(rig_a, map_a, joint),
                                   atol=1e-9, err_msg=joint)


# The one known difference: remocap's "Chest" joint (no landmark) is found by its name alone.
NAME_ONLY = {("humanoid", "remocap"): {"Chest"}}


# ---- presets --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(RIGS))
def test_each_preset_is_detected_and_complete_with_sides_right(name):
    build, preset_name = RIGS[name]
    rig = build()
    detected, score = detect_preset(rig)
    assert detected == preset_name
    assert score >= 20
    left = true_left(rig)
    for skeleton in SKELETONS:
        mapping = resolve_mapping(rig, skeleton)
        assert mapping.preset == preset_name
        assert mapping.missing_required == [], (skeleton.name, mapping.missing_required)
        require_complete(mapping, name)  # no error
        check_sides(rig, mapping, skeleton, left)
    mapping = resolve_mapping(rig, CMU)
    for joint, bone in EXPECTED.get(name, {}).items():
        assert mapping.joint_to_bone[joint] == bone, joint


def test_bvh_end_sites_stand_in_for_tails():
    """A BVH has no bone tails: tail landmarks read the end-site joint below the bone."""
    rig = bvh_rig(CMU_BVH)
    mapping = resolve_mapping(rig, CMU)
    assert mapping.tail_joints == set()
    assert mapping.joint_to_bone["LThumbEnd"] == "LThumbEnd"
    assert mapping.joint_to_bone["LeftHandIndex1End"] == "LeftHandIndex1End"
    assert set(mapping.finger_bones) == {("left", "thumb"), ("left", "index"), ("right", "thumb"),
                                         ("right", "index")}


# ---- the structural matcher --------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(RIGS))
def test_structure_alone_agrees_with_the_names(name):
    rig = RIGS[name][0]()
    left = true_left(rig)
    for skeleton in SKELETONS:
        by_name = resolve_mapping(rig, skeleton)
        by_shape = resolve_mapping(rig, skeleton, preset=STRUCTURE)
        assert by_shape.preset == STRUCTURE
        assert by_shape.missing_required == []
        same_points(rig, by_name, rig, by_shape, skeleton, NAME_ONLY.get((name, skeleton.name), ()))
        check_sides(rig, by_shape, skeleton, left)
    assert by_shape.finger_bones == by_name.finger_bones


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("name", sorted(RIGS))
def test_renamed_b00_rigs_map_with_no_typing(name, seed):
    rig = RIGS[name][0]()
    anon, renamed = anonymous(rig, seed)
    left = true_left(rig)
    assert detect_preset(anon)[0] == STRUCTURE
    for skeleton in SKELETONS:
        by_name = resolve_mapping(rig, skeleton)
        mapping = resolve_mapping(anon, skeleton)
        assert mapping.preset == STRUCTURE and mapping.missing_required == []
        check_sides(anon, mapping, skeleton, left)
        skip = NAME_ONLY.get((name, skeleton.name), set())
        assert {j: renamed[b] for j, b in by_name.joint_to_bone.items() if j not in skip
                and j not in by_name.tail_joints and not j.endswith("End")} == \
            {j: b for j, b in mapping.joint_to_bone.items() if j not in skip
             and j not in mapping.tail_joints and not j.endswith("End")}
        same_points(rig, by_name, anon, mapping, skeleton, skip)
    fingers = {k: tuple(renamed[b] for b in v) for k, v in by_name.finger_bones.items()}
    assert mapping.finger_bones == fingers


@pytest.mark.parametrize("axis,degrees", [((0, 0, 1), 90.0), ((0, 0, 1), 200.0), ((1, 0, 0), 90.0),
                                          ((1, 1, 0), 130.0)])
def test_left_and_right_follow_the_rig_not_its_axes(axis, degrees):
    """Turned any way (Z-up facing +X, lying on its back, ...), the left is still found."""
    for name in ("rigify", "mixamo", "cmu_rig"):
        rig = RIGS[name][0]()
        anon, renamed = anonymous(turned(rig, axis, degrees), 3)
        mapping = resolve_mapping(anon, CMU)
        assert mapping.missing_required == []
        expected = resolve_mapping(rig, CMU)
        for joint in ("LeftUpLeg", "RightUpLeg", "LeftArm", "RightHand", "LeftHandIndex1", "RThumbEnd"):
            assert mapping.joint_to_bone[joint] == renamed[expected.joint_to_bone[joint]], (name, joint)


def with_helpers(rig: RigHierarchy) -> RigHierarchy:
    """The rig with a root bone on the floor above everything, twist bones beside each limb
    segment, zero-length share bones, and IK targets and poles hanging from the root."""
    up = np.array([0.0, 0.0, 1.0]) if np.ptp(rig.heads[:, 2]) > np.ptp(rig.heads[:, 1]) else \
        np.array([0.0, 1.0, 0.0])
    floor = rig.heads.min(axis=0) * up
    names, parents = ["root"] + list(rig.names), [-1] + [p + 1 if p >= 0 else 0 for p in rig.parents]
    heads, tails = [floor] + list(rig.heads), [floor + 0.2 * rig.height() * up] + list(rig.tails)
    for i, name in enumerate(rig.names):
        kids = rig.children(i)
        if len(kids) == 1:  # a twist bone half-way along the segment, and a share bone at its head
            mid = 0.5 * (rig.heads[i] + rig.heads[kids[0]])
            names += [f"{name}_twist", f"{name}_share"]
            parents += [i + 1, i + 1]
            heads += [mid, rig.heads[i].copy()]
            tails += [mid + 0.25 * (rig.heads[kids[0]] - rig.heads[i]), rig.heads[i] + 0.01 * up]
    for target in range(0, rig.num_bones, 7):  # IK/control bones: floating, parented to the root
        names += [f"ctrl{target}"]
        parents += [0]
        heads += [rig.heads[target] + 0.05 * rig.height() * np.array([0.0, -1.0, 0.0])]
        tails += [heads[-1] + 0.05 * rig.height() * up]
    return RigHierarchy(tuple(names), tuple(parents), np.array(heads), np.array(tails))


@pytest.mark.parametrize("name", ["rigify", "mixamo", "unreal", "humanoid"])
def test_helper_and_control_bones_are_passed_over(name):
    rig = RIGS[name][0]()
    busy, _ = anonymous(with_helpers(rig), 5)
    clean = resolve_mapping(rig, CMU)
    renamed = {b: b for b in rig.names}
    noisy = resolve_mapping(busy, CMU)
    assert noisy.preset == STRUCTURE and noisy.missing_required == []
    check_sides(busy, noisy, CMU, true_left(rig))
    full = with_helpers(rig)
    _, renamed = anonymous(full, 5)
    for joint, bone in clean.joint_to_bone.items():
        if joint in clean.tail_joints:
            continue
        assert noisy.joint_to_bone[joint] == renamed[bone], joint


def control_rig() -> RigHierarchy:
    """The Rigify deform bones inside a control rig: an ORG copy of every DEF bone at the same
    place (the DEF chain hanging from ORG-spine), IK chains for the limbs from a root on the
    floor; only the DEF bones deform."""
    layout = rig_layouts.rigify_layout()
    rows = [("root", None, (0, 0, 0), (0, 0.3, 0))]
    for prefix, top in (("ORG-", "root"), ("DEF-", "ORG-spine")):  # the DEF chain hangs from ORG
        for name, parent, head, tail, _roll in layout:
            rows.append((name.replace("DEF-", prefix), parent.replace("DEF-", prefix) if parent else top,
                         head, tail))
    for name, parent, head, tail, _roll in layout:
        if any(k in name for k in ("thigh", "shin", "foot", "upper_arm", "forearm", "hand")):
            chained = parent is not None and any(k in parent for k in ("thigh", "shin", "upper_arm", "forearm"))
            rows.append((name.replace("DEF-", "MCH-ik-"),
                         parent.replace("DEF-", "MCH-ik-") if chained else "root", head, tail))
    names = [r[0] for r in rows]
    return RigHierarchy(tuple(names), tuple(names.index(r[1]) if r[1] else -1 for r in rows),
                        np.array([r[2] for r in rows], float), np.array([r[3] for r in rows], float),
                        tuple(n.startswith("DEF-") for n in names))


def test_only_deforming_bones_are_matched_where_known():
    rig = control_rig()
    clean = resolve_mapping(from_layout(rig_layouts.rigify_layout()), CMU)
    anon, renamed = anonymous(rig, 2)
    mapping = resolve_mapping(anon, CMU)
    assert mapping.preset == STRUCTURE and mapping.missing_required == []
    for joint, bone in clean.joint_to_bone.items():
        assert mapping.joint_to_bone[joint] == renamed[bone], joint
    assert len(mapping.finger_bones) == 10
    blind = RigHierarchy(anon.names, anon.parents, anon.heads, anon.tails)  # no deform flags
    assert resolve_mapping(blind, CMU).joint_to_bone["Hips"] == renamed["ORG-spine"]  # why they matter


def test_names_that_follow_no_preset_on_one_arm_are_completed_by_structure():
    layout = rig_layouts.mixamo_layout()
    odd = {n: n.replace("mixamorig:LeftFore", "arm_bit_").replace("mixamorig:LeftHand", "hand_bit_")
           for n, *_ in layout}
    rig = from_layout(layout, lambda n: odd[n])
    mapping = resolve_mapping(rig, CMU)
    assert mapping.preset == "mixamo+" + STRUCTURE
    assert mapping.missing_required == []
    assert mapping.joint_to_bone["LeftForeArm"] == "arm_bit_Arm"
    assert mapping.joint_to_bone["LeftHand"] == "hand_bit_"
    assert mapping.joint_to_bone["LeftHandIndex1"] == "hand_bit_Index1"
    assert mapping.finger_bones[("left", "pinky")] == ("hand_bit_Pinky1", "hand_bit_Pinky2", "hand_bit_Pinky3")
    check_sides(rig, mapping, CMU, np.array([1.0, 0.0, 0.0]))


def test_a_few_names_that_happen_to_match_do_not_outvote_the_structure():
    rig, renamed = anonymous(from_layout(rig_layouts.rigify_layout()), 6)
    names = list(rig.names)
    names[names.index(renamed["DEF-spine.005"])] = "Head"     # the mid neck, named "Head"
    names[names.index(renamed["DEF-spine.001"])] = "Spine1"   # the low spine, named "Spine1"
    odd = RigHierarchy(tuple(names), rig.parents, rig.heads, rig.tails)
    assert detect_preset(odd)[0] == STRUCTURE
    mapping = resolve_mapping(odd, CMU)
    assert mapping.preset == STRUCTURE and mapping.missing_required == []
    assert mapping.joint_to_bone["Head"] == renamed["DEF-spine.006"]
    assert mapping.joint_to_bone["Spine1"] == renamed["DEF-spine.004"]
    assert resolve_mapping(odd, CMU, overrides={"Head": "Head"}).joint_to_bone["Head"] == "Head"


def test_no_humanoid_no_guess():
    """A chain, a rig with one arm's hand and forearm deleted (its fingers on the upper arm)
    and the iClone BVH's OFFSET pose (legs pointing up) are refused, not guessed at."""
    snake = RigHierarchy(tuple(f"s{i}" for i in range(12)), (-1,) + tuple(range(11)),
                         np.array([[0.0, 0.1 * i, 0.0] for i in range(12)]))
    assert match_structure(snake) is None
    assert resolve_mapping(snake, CMU).missing_required
    layout = [row for row in rig_layouts.mixamo_layout()
              if row[0] not in ("mixamorig:LeftForeArm", "mixamorig:LeftHand")]
    layout = [(n, "mixamorig:LeftArm" if p in ("mixamorig:LeftForeArm", "mixamorig:LeftHand") else p, h, t)
              for n, p, h, t in layout]
    anon, _ = anonymous(from_layout(layout), 0)
    mapping = resolve_mapping(anon, CMU)
    assert {"LeftForeArm", "LeftHand"} <= set(mapping.missing_required)
    cc_offsets = bvh_rig(CC_BVH / "001_01.bvh")
    assert match_structure(anonymous(cc_offsets, 0)[0]) is None
    with pytest.raises(MappingError, match="required joint"):
        require_complete(resolve_mapping(anonymous(cc_offsets, 0)[0], CMU), "the BVH 001_01")


# ---- joint fill-in and the required-joint rules -------------------------------------------
def test_a_rig_without_stubs_neck_or_clavicles_is_complete_and_filled():
    rig = from_layout(rig_layouts.humanoid_layout())
    mapping = resolve_mapping(rig, CMU)
    assert mapping.missing_required == []
    assert {"LHipJoint", "RHipJoint", "LowerBack", "Neck", "Neck1", "LeftShoulder"} <= mapping.filled
    assert mapping_status(mapping, CMU) == (
        "Complete; 7 body joints placed from their neighbours (LHipJoint, RHipJoint, LowerBack, "
        "Neck, Neck1, LeftShoulder, RightShoulder); 6 finger joints unmapped (fingers skipped)")
    heads, tails = rig.heads[None], rig.tails[None]
    joints = joints_from_bones(heads, tails, {n: i for i, n in enumerate(rig.names)}, mapping, CMU)[0]
    at = {n: joints[CMU.index(n)] for n in CMU.joint_names}
    bone = {n: rig.heads[rig.index(n)] for n in rig.names}
    assert np.isfinite(joints).all()
    np.testing.assert_allclose(at["LHipJoint"], bone["Hips"])
    np.testing.assert_allclose(at["LowerBack"], bone["Hips"])
    np.testing.assert_allclose(at["Spine1"], bone["Neck"])
    np.testing.assert_allclose(at["Neck"], at["Spine1"])
    np.testing.assert_allclose(at["LeftShoulder"], at["Spine1"])
    np.testing.assert_allclose(at["Neck1"], 0.5 * (bone["Neck"] + bone["Head"]))
    hand = rig.index("Hand_L")
    np.testing.assert_allclose(at["LeftHandIndex1"], rig.tails[hand])  # along the hand bone
    ratio = 0.57306 / 0.71079  # the next segment as long as the cmu rest offsets suggest
    np.testing.assert_allclose(at["LeftHandIndex1End"], rig.tails[hand] + (rig.tails[hand] - rig.heads[hand]) * ratio)
    remocap = resolve_mapping(rig, REMOCAP)
    assert remocap.missing_required == [] and "Spine" in remocap.filled


def studio_rig() -> RigHierarchy:
    """The real CMU take's rest pose on a 19-joint studio skeleton (UpperArm_L-style names) whose
    Chest starts at the neck base and carries the arms, its Neck starting mid-neck."""
    cmu = bvh_rig(CMU_BVH)
    table = {"Hips": ("Hips", None), "Spine": ("Spine", "Hips"), "Chest": ("Spine1", "Spine"),
             "Neck": ("Neck1", "Chest"), "Head": ("Head", "Neck"), "HeadEnd": ("HeadEnd", "Head")}
    for s, side in (("L", "Left"), ("R", "Right")):
        table.update({f"UpperArm_{s}": (f"{side}Arm", "Chest"), f"LowerArm_{s}": (f"{side}ForeArm", f"UpperArm_{s}"),
                      f"Hand_{s}": (f"{side}Hand", f"LowerArm_{s}"), f"HandEnd_{s}": (f"{side}HandIndex1", f"Hand_{s}"),
                      f"UpperLeg_{s}": (f"{side}UpLeg", "Hips"), f"LowerLeg_{s}": (f"{side}Leg", f"UpperLeg_{s}"),
                      f"Foot_{s}": (f"{side}Foot", f"LowerLeg_{s}"), f"Toes_{s}": (f"{side}ToeBase", f"Foot_{s}"),
                      f"ToesEnd_{s}": (f"{side}ToeBaseEnd", f"Toes_{s}")})
    names = list(table)
    return RigHierarchy(tuple(names), tuple(names.index(p) if p else -1 for _, p in table.values()),
                        np.array([cmu.heads[cmu.index(src)] for src, _ in table.values()]))


def test_a_chest_that_carries_the_arms_at_the_neck_base_is_the_chest_top():
    rig = studio_rig()
    for preset_name in ("auto", STRUCTURE):
        mapping = resolve_mapping(rig, CMU, preset=preset_name)
        assert mapping.missing_required == []
        assert mapping.joint_to_bone["Spine1"] == "Chest" and mapping.joint_to_bone["Neck1"] == "Neck"
        assert mapping.joint_to_bone["Spine"] == "Spine" and mapping.joint_to_bone["Head"] == "Head"
        assert mapping.joint_to_bone["LeftArm"] == "UpperArm_L"
        check_sides(rig, mapping, CMU, np.array([1.0, 0.0, 0.0]))
    assert resolve_mapping(rig, CMU).preset == "humanoid"
    anon, renamed = anonymous(rig, 4)
    mapping = resolve_mapping(anon, CMU)
    assert mapping.joint_to_bone["Spine1"] == renamed["Chest"] and mapping.missing_required == []


def test_fill_in_without_tails_uses_the_skeletons_rest_proportions():
    rig = bvh_rig(CMU_BVH)
    overrides = {"LeftHandIndex1": "", "LeftHandIndex1End": "", "Neck1": ""}
    mapping = resolve_mapping(rig, CMU, overrides=overrides)
    assert mapping.missing_required == [] and "Neck1" in mapping.filled
    pos = rig.heads[None]
    joints = joints_from_bones(pos, None, {n: i for i, n in enumerate(rig.names)}, mapping, CMU)[0]
    at = {n: joints[CMU.index(n)] for n in CMU.joint_names}
    forearm = at["LeftHand"] - at["LeftForeArm"]
    expected = at["LeftHand"] + forearm * 0.71079 / 3.33312  # the cmu rest offsets' ratio
    np.testing.assert_allclose(at["LeftHandIndex1"], expected, atol=1e-4)
    np.testing.assert_allclose(at["Neck1"], 0.5 * (at["Neck"] + at["Head"]))
    bvh_index1 = rig.heads[rig.index("LeftHandIndex1")]
    assert np.linalg.norm(at["LeftHandIndex1"] - bvh_index1) < 0.2 * np.linalg.norm(forearm)
    with pytest.raises(ValueError, match="shape"):
        fill_missing_joints(pos, mapping, CMU)


def test_required_joint_unmapped_by_override_is_reported():
    rig = from_layout(rig_layouts.mixamo_layout())
    mapping = resolve_mapping(rig, CMU, overrides={"RightHand": "", "LeftHand": "gone",
                                                   "Head": "mixamorig:Neck", "NotAJoint": "x"})
    assert mapping.missing_required == ["RightHand"]
    assert mapping.joint_to_bone["Head"] == "mixamorig:Neck"
    assert mapping.joint_to_bone["LeftHand"] == "mixamorig:LeftHand"  # stale: back to the preset
    assert mapping.stale_overrides == {"LeftHand": "gone"}
    with pytest.raises(MappingError) as err:
        require_complete(mapping, "actor.bvh")
    msg = str(err.value)
    assert "actor.bvh" in msg and "RightHand" in msg and "--mapping" in msg and "no longer exist" in msg
    with pytest.raises(MappingError, match="unknown mapping preset 'mixamoo'"):
        resolve_mapping(rig, CMU, preset="mixamoo")
    forced = resolve_mapping(rig, CMU, preset="rigify")
    assert forced.preset == "rigify" and "Hips" in forced.missing_required


# ---- descriptions -----------------------------------------------------------------------------
def test_every_joint_of_every_skeleton_has_a_plain_description():
    for skeleton in SKELETONS:
        words = [joint_description(skeleton, j) for j in skeleton.joint_names]
        assert len(set(words)) == len(words), skeleton.name
        for joint, text in zip(skeleton.joint_names, words):
            assert text and text != joint.lower()
            side = "left" if joint.startswith(("Left", "L")) and joint != "LowerBack" else \
                "right" if joint.startswith(("Right", "R")) else None
            if side:
                assert text.startswith(side), (joint, text)
    assert joint_description(CMU, "Neck1") == "upper neck"
    assert joint_description(CMU, "LHipJoint") == "left hip (pelvis side)"
    assert joint_description(CMU, "LowerBack") == "lower back"
    assert joint_description(CMU, "Spine1") == "upper chest / neck base"
    assert joint_description(CMU, "RThumbEnd") == "right thumb tip"
    assert joint_description(REMOCAP, "LeftHandPinky1") == "left pinky finger base (first knuckle)"
    assert joint_description(SOMOF, "LeftShoulder") == "left shoulder (top of the upper arm)"
    with pytest.raises(KeyError, match="no joint 'Nope'"):
        joint_description(CMU, "Nope")


# ---- mapping files --------------------------------------------------------------------------
def test_mapping_files_load_and_bad_ones_say_what_to_fix(tmp_path):
    rig = from_layout(rig_layouts.humanoid_layout())
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"Neck1": "Neck", "LeftToeBase": None}))
    overrides = load_mapping_file(good, CMU, rig)
    assert overrides == {"Neck1": "Neck", "LeftToeBase": ""}
    mapping = resolve_mapping(rig, CMU, overrides=overrides)
    assert mapping.joint_to_bone["Neck1"] == "Neck" and "LeftToeBase" not in mapping.joint_to_bone
    cases = {
        "missing.json": (None, "does not exist"),
        "broken.json": ('{"Hips": "Hips",}', "not valid JSON"),
        "list.json": ('["Hips"]', "one JSON object"),
        "number.json": ('{"Hips": 3}', "must be strings"),
        "joint.json": ('{"Neck_1": "Neck"}', "not joints of skeleton 'cmu' \\(did you mean 'Neck1'"),
        "bone.json": ('{"Neck1": "Nek"}', "no bone\\(s\\) \\['Nek'\\] \\(did you mean 'Neck'"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(MappingError, match=message):
            load_mapping_file(path, CMU, rig)


def test_presets_name_only_known_landmarks():
    from model_core.rig.joints import SKELETON_SPECS
    from model_core.rig.naming import FINGERS

    known = {"finger_base.S"} | {f"{f}{k}.S" for f in FINGERS for k in ("1", "2", "3", "_tip")}
    for make in SKELETON_SPECS.values():
        for spec in make().values():
            if spec.landmark:
                lm = spec.landmark
                known.add(lm[:-2] + ".S" if lm[-2:] in (".L", ".R") else lm)
    for name, table in PRESETS.items():
        assert set(table) <= known, (name, set(table) - known)


# ---- mappings that make no body are refused, naming the joints ---------------------------------
def _refused(overrides: dict[str, str], *needles: str) -> str:
    rig = from_layout(rig_layouts.mixamo_layout())
    mapping = resolve_mapping(rig, CMU, overrides=overrides)
    with pytest.raises(MappingError) as err:
        require_complete(mapping, "actor.bvh")
    for needle in needles:
        assert needle in str(err.value), (needle, str(err.value))
    return str(err.value)


def test_every_shipped_style_rig_maps_to_a_plausible_body():
    for convention in ("mixamo", "unreal", "smplx"):
        rig = renamed_mixamo(convention) if convention != "mixamo" else from_layout(rig_layouts.mixamo_layout())
        mapping = resolve_mapping(rig, CMU)
        if not mapping.missing_required:
            require_complete(mapping, convention)
    require_complete(resolve_mapping(rig_from_bvh(read_bvh(CMU_BVH)), CMU), "the CMU file")


def test_one_bone_for_two_joints_is_refused_naming_both():
    _refused({"LeftForeArm": "mixamorig:LeftArm"}, "stands for", "LeftArm, LeftForeArm", "mixamorig:LeftArm")


def test_six_joints_on_the_hips_bone_are_refused():
    message = _refused({j: "mixamorig:Hips" for j in ("Spine", "Spine1", "LeftUpLeg", "RightUpLeg", "Neck")},
                       "mixamorig:Hips", "stands for")
    assert all(j in message for j in ("Hips", "Spine", "Spine1", "LeftUpLeg", "RightUpLeg", "Neck"))


def test_hips_and_head_swapped_are_refused():
    _refused({"Hips": "mixamorig:Head", "Head": "mixamorig:Hips"}, "no plausible body", "Hips")


def test_feet_above_the_hips_are_refused_in_an_armatures_rest_pose():
    rig = from_layout(rig_layouts.mixamo_layout())
    flipped = RigHierarchy(rig.names, rig.parents, rig.heads * [1, 1, -1], rig.tails * [1, 1, -1])
    require_complete(resolve_mapping(flipped, CMU), "upside down")   # upside down is still a body
    mixed = {"LeftFoot": "mixamorig:LeftArm", "LeftToeBase": "mixamorig:LeftForeArm",
             "LeftArm": "mixamorig:LeftFoot", "LeftForeArm": "mixamorig:LeftToeBase"}
    _refused(mixed, "no plausible body")


def test_a_mapping_file_nested_100000_deep_is_refused_in_one_line(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(MappingError, match="nests 100000 levels deep"):
        load_mapping_file(path, CMU)
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps({"Head": "mixamorig:Head"}).encode())
    assert load_mapping_file(bom, CMU) == {"Head": "mixamorig:Head"}
