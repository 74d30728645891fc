"""Rig mapping with real bpy: preset detection per convention, side normalization, overrides,
missing-joint errors, finger chains; and the slotted-action helper."""
from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

import rigs
from model_core.skeleton import preset
from remos_blender import anim_compat
from remos_blender.bake import rig_rest
from remos_blender.rig_mapping import (
    OVERRIDE_KEY, MappingError, clear_overrides, detect_preset, finger_bone_names, finger_chains,
    require_complete, resolve_mapping, set_override, split_side,
)

CMU = preset("cmu")
REQUIRED = ["Hips", "Spine1", "Head", "LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot",
            "RightFoot", "LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftHand", "RightHand"]

BUILDERS = {
    "cmu_bvh": rigs.build_cmu_rig, "mixamo": rigs.build_mixamo_rig, "rigify": rigs.build_rigify_rig,
    "unreal": lambda: rigs.build_renamed_rig("unreal"), "smplx": lambda: rigs.build_renamed_rig("smplx"),
}
# (model joint, expected bone) per convention; "tail" joints map to the bone's tail
EXPECTED = {
    "cmu_bvh": {"Hips": "Hips", "LeftHand": "LeftHand", "LHipJoint": "LHipJoint",
                "LeftHandIndex1End": "LeftHandIndex1", "LThumbEnd": "LThumb"},
    "mixamo": {"Hips": "mixamorig:Hips", "Spine1": "mixamorig:Neck", "Spine": "mixamorig:Spine1",
               "LeftHand": "mixamorig:LeftHand", "RightUpLeg": "mixamorig:RightUpLeg",
               "LeftHandIndex1": "mixamorig:LeftHandIndex1",
               "LeftHandIndex1End": "mixamorig:LeftHandIndex3", "RThumbEnd": "mixamorig:RightHandThumb3"},
    "rigify": {"Hips": "DEF-spine", "Spine1": "DEF-spine.004", "Head": "DEF-spine.006",
               "LeftUpLeg": "DEF-thigh.L", "RightLeg": "DEF-shin.R", "LeftArm": "DEF-upper_arm.L",
               "RightForeArm": "DEF-forearm.R", "LeftHand": "DEF-hand.L",
               "LeftHandIndex1": "DEF-f_index.01.L", "LThumbEnd": "DEF-thumb.03.L"},
    "unreal": {"Hips": "pelvis", "LeftUpLeg": "thigh_l", "RightLeg": "calf_r", "LeftToeBase": "ball_l",
               "Spine1": "neck_01", "LeftArm": "upperarm_l", "RightHand": "hand_r",
               "LeftHandIndex1": "index_01_l", "LeftHandIndex1End": "index_03_l"},
    "smplx": {"Hips": "pelvis", "LeftUpLeg": "left_hip", "RightFoot": "right_ankle",
              "LeftArm": "left_shoulder", "LeftShoulder": "left_collar", "LeftHand": "left_wrist",
              "RightHandIndex1": "right_index1", "LThumbEnd": "left_thumb3"},
}


@pytest.mark.parametrize("convention", sorted(BUILDERS))
def test_each_convention_is_detected_and_fully_mapped(scene, convention):
    obj = BUILDERS[convention]()
    name, score = detect_preset(obj)
    assert name == convention
    assert score >= 25
    mapping = resolve_mapping(obj, CMU)
    assert mapping.preset == convention
    assert mapping.missing_required == []
    for joint, bone in EXPECTED[convention].items():
        assert mapping.joint_to_bone[joint] == bone, joint
    assert {"LeftHandIndex1End", "RightHandIndex1End", "LThumbEnd", "RThumbEnd"} <= mapping.tail_joints
    assert "LeftHandIndex1" not in mapping.tail_joints
    require_complete(mapping, obj)  # no error


def test_mapped_sides_are_the_anatomical_sides(scene):
    """Left joints land on bones whose rest heads are on the character's left (+X)."""
    for builder in (rigs.build_cmu_rig, rigs.build_mixamo_rig, rigs.build_rigify_rig):
        obj = builder()
        mapping = resolve_mapping(obj, CMU)
        mw = np.array(obj.matrix_world)
        for joint in ("LeftUpLeg", "LeftArm", "LeftHand", "RightUpLeg", "RightArm", "RightHand"):
            head = mw[:3, :3] @ np.array(obj.data.bones[mapping.joint_to_bone[joint]].head_local)
            assert (head[0] > 0) == joint.startswith("Left"), (obj.name, joint)
        bpy.data.objects.remove(obj)


@pytest.mark.parametrize("name,expected", [
    ("DEF-thigh.L", ("defthigh", "L")), ("DEF-thigh_l", ("defthigh", "L")),
    ("def-thigh.r", ("defthigh", "R")), ("thigh_r", ("thigh", "R")), ("Thigh.R", ("thigh", "R")),
    ("mixamorig:LeftUpLeg", ("upleg", "L")), ("mixamorig5:RightHand", ("hand", "R")),
    ("left_hip", ("hip", "L")), ("RIGHT_HIP", ("hip", "R")), ("L_Hand", ("hand", "L")),
    ("R_hand", ("hand", "R")), ("LHipJoint", ("hipjoint", "L")), ("RThumb", ("thumb", "R")),
    ("LowerBack", ("lowerback", None)), ("ROOT", ("root", None)), ("DEF-upper_arm.L.001", ("defupperarm001", "L")),
    ("spine_01", ("spine01", None)), ("Left", ("left", None)),
])
def test_split_side(name, expected):
    assert split_side(name) == expected


def test_other_side_conventions_on_a_rigify_rig(scene):
    """`.L` renamed to `_l`, `_R`, lower case: the same bones are found."""
    obj = rigs.build_rigify_rig()
    before = resolve_mapping(obj, CMU).joint_to_bone
    for i, bone in enumerate(list(obj.data.bones)):
        n = bone.name
        if n.endswith(".L") or ".L." in n:
            bone.name = n.replace(".L", "_l" if i % 2 else "_L")
        elif n.endswith(".R") or ".R." in n:
            bone.name = n.replace(".R", "_r").lower()
    mapping = resolve_mapping(obj, CMU)
    assert mapping.preset == "rigify" and mapping.missing_required == []
    assert mapping.joint_to_bone["LeftUpLeg"] in ("DEF-thigh_l", "DEF-thigh_L")
    assert mapping.joint_to_bone["RightHand"] == "def-hand_r"
    assert len(mapping.joint_to_bone) == len(before)
    assert len(finger_bone_names(obj, mapping)) == 10


def test_overrides_are_stored_on_the_armature_and_win(scene):
    obj = rigs.build_rigify_rig("Reactor")
    set_override(obj, "LeftHand", "DEF-forearm.L.001")
    assert json.loads(obj[OVERRIDE_KEY]) == {"LeftHand": "DEF-forearm.L.001"}
    assert resolve_mapping(obj, CMU).joint_to_bone["LeftHand"] == "DEF-forearm.L.001"
    set_override(obj, "LeftHand", None)  # back to the preset
    assert resolve_mapping(obj, CMU).joint_to_bone["LeftHand"] == "DEF-hand.L"
    set_override(obj, "RightHand", "")   # deliberately unmapped
    mapping = resolve_mapping(obj, CMU)
    assert "RightHand" not in mapping.joint_to_bone
    assert mapping.missing_required == ["RightHand"]
    # an override written by hand as an IDProperty dict is honoured too
    obj[OVERRIDE_KEY] = {"Head": "DEF-spine.005"}
    assert resolve_mapping(obj, CMU).joint_to_bone["Head"] == "DEF-spine.005"
    clear_overrides(obj)
    assert OVERRIDE_KEY not in obj
    assert resolve_mapping(obj, CMU).joint_to_bone["Head"] == "DEF-spine.006"
    with pytest.raises(MappingError, match="no bone 'hand_typo'"):
        set_override(obj, "LeftHand", "hand_typo")


def test_missing_required_joints_error_names_armature_joints_and_fix(scene):
    obj = rigs.build_mixamo_rig("Hero")
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for name in ("mixamorig:LeftHand", "mixamorig:LeftForeArm"):
        obj.data.edit_bones.remove(obj.data.edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    mapping = resolve_mapping(obj, CMU)
    assert mapping.missing_required == ["LeftForeArm", "LeftHand"]
    with pytest.raises(MappingError) as err:
        require_complete(mapping, obj)
    msg = str(err.value)
    assert "'Hero'" in msg and "LeftForeArm" in msg and "LeftHand" in msg
    assert "ReMoS panel" in msg and "RightHand" not in msg
    # an override naming a bone that was deleted is reported, not silently used
    obj[OVERRIDE_KEY] = json.dumps({"LeftHand": "gone"})
    mapping = resolve_mapping(obj, CMU)
    assert mapping.stale_overrides == {"LeftHand": "gone"}
    with pytest.raises(MappingError, match="no longer exist"):
        require_complete(mapping, obj)


def test_fingerless_rig_is_complete_with_fingers_optional(scene):
    obj = rigs.build_mixamo_rig()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for eb in list(obj.data.edit_bones):
        if "Thumb" in eb.name or "Index" in eb.name or "Middle" in eb.name or "Ring" in eb.name \
                or "Pinky" in eb.name:
            obj.data.edit_bones.remove(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    mapping = resolve_mapping(obj, CMU)
    assert mapping.missing_required == []
    assert {"LeftHandIndex1", "LeftHandIndex1End", "LThumbEnd"} <= set(mapping.missing_optional)
    assert finger_chains(obj, mapping) == []


def test_not_an_armature(scene):
    mesh = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    with pytest.raises(MappingError, match="'Cube' is a mesh, not an armature"):
        resolve_mapping(mesh, CMU)


def test_finger_chains_index_rig_rest_order(scene):
    obj = rigs.build_rigify_rig()
    rest = rig_rest(obj)
    chains = finger_chains(obj, resolve_mapping(obj, CMU))
    assert len(chains) == 10
    by = {(c.side, c.finger): [rest.bone_names[b] for b in c.bones] for c in chains}
    assert by[("left", "index")] == ["DEF-f_index.01.L", "DEF-f_index.02.L", "DEF-f_index.03.L"]
    assert by[("right", "thumb")] == ["DEF-thumb.01.R", "DEF-thumb.02.R", "DEF-thumb.03.R"]
    cmu = rigs.build_cmu_rig()
    short = {(c.side, c.finger): len(c.bones) for c in finger_chains(cmu, resolve_mapping(cmu, CMU))}
    assert short == {("left", "thumb"): 1, ("left", "index"): 1, ("right", "thumb"): 1,
                     ("right", "index"): 1}


def test_remocap_skeleton_maps_onto_mixamo(scene):
    obj = rigs.build_mixamo_rig()
    mapping = resolve_mapping(obj, preset("remocap"))
    assert mapping.missing_required == []
    assert mapping.joint_to_bone["LeftHandMiddle1"] == "mixamorig:LeftHandMiddle1"
    assert mapping.joint_to_bone["RightHandPinky3End"] == "mixamorig:RightHandPinky3"
    assert "RightHandPinky3End" in mapping.tail_joints
    assert mapping.joint_to_bone["HeadEnd"] == "mixamorig:HeadTop_End"


def _anonymize(obj) -> dict[str, str]:
    """Rename every bone b00, b01, ... (in Blender's bone order); old name -> new name."""
    renamed = {}
    for k, bone in enumerate(list(obj.data.bones)):
        old = bone.name
        bone.name = f"b{k:02d}"
        renamed[old] = bone.name
    return renamed


@pytest.mark.parametrize("convention", ["mixamo", "rigify", "cmu_bvh"])
def test_renamed_bones_map_by_structure_with_sides_in_the_world(scene, convention):
    """Bones named b00..bNN: the structural matcher maps them as the names did, in armature
    space (the Mixamo rig is Y-up data turned by its object), left on the world's +X."""
    obj = BUILDERS[convention]()
    by_name = resolve_mapping(obj, CMU)
    fingers = finger_bone_names(obj, by_name)
    renamed = _anonymize(obj)
    name, score = detect_preset(obj)
    assert name == "structure" and score >= 25
    mapping = resolve_mapping(obj, CMU)
    assert mapping.preset == "structure" and mapping.missing_required == []
    require_complete(mapping, obj)
    for joint, bone in by_name.joint_to_bone.items():
        if joint not in by_name.tail_joints:
            assert mapping.joint_to_bone[joint] == renamed[bone], joint
    mw = np.array(obj.matrix_world)
    for joint in ("LeftUpLeg", "LeftArm", "LeftHand", "RightUpLeg", "RightArm", "RightHand"):
        head = mw[:3, :3] @ np.array(obj.data.bones[mapping.joint_to_bone[joint]].head_local)
        assert (head[0] > 0) == joint.startswith("Left"), joint
    assert finger_bone_names(obj, mapping) == {k: [renamed[b] for b in v] for k, v in fingers.items()}
    assert len(finger_chains(obj, mapping)) == len(fingers) >= 4


def test_mapping_list_describes_joints_and_counts_body_and_finger_joints(scene):
    from remos_blender import mapping_list

    settings = scene.remos
    obj = rigs.build_mixamo_rig()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for eb in list(obj.data.edit_bones):
        if any(f in eb.name for f in ("Thumb", "Index", "Middle", "Ring", "Pinky")):
            obj.data.edit_bones.remove(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    settings.actor = obj
    settings.mapping_target = "ACTOR"
    mapping_list.fill_mapping_rows(bpy.context)
    rows = {r.joint: r for r in settings.mapping_rows}
    assert rows["Neck1"].description == "upper neck"
    assert rows["LHipJoint"].description == "left hip (pelvis side)"
    assert rows["Spine1"].description == "upper chest / neck base"
    assert settings.mapping_message == (
        "Complete; 5 body joints placed from their neighbours (LHipJoint, RHipJoint, LowerBack, "
        "Neck, Neck1); 6 finger joints unmapped (fingers skipped)")


# ---- the slotted-action helper ------------------------------------------------------------
def test_new_action_assign_and_fcurves(scene):
    obj = rigs.build_cmu_rig()
    action = anim_compat.new_action_for(obj, "Made")
    assert anim_compat.current_action(obj) is None   # creating does not assign
    fc = anim_compat.new_fcurve(action, obj, 'pose.bones["LeftHand"].rotation_quaternion', 1, "LeftHand")
    fc.keyframe_points.insert(3, 0.5)
    fc.keyframe_points.insert(9, 0.1)
    assert len(anim_compat.fcurves_for(action, obj)) == 1
    anim_compat.assign_action(obj, action)
    assert anim_compat.current_action(obj) == action
    if anim_compat.SLOTTED:
        assert obj.animation_data.action_slot is not None
    scene.frame_set(3)
    assert obj.pose.bones["LeftHand"].rotation_quaternion[1] == pytest.approx(0.5)
    assert anim_compat.action_keyed_frames(action, obj) == [3, 9]
    assert anim_compat.action_keyed_frames(action, obj, bone_names=["Head"]) == []
    assert anim_compat.action_keyed_frames(None, obj) == []


def test_keyed_frames_of_a_user_keyed_action(scene):
    """Actions made by keyframe_insert (Blender's own slot naming) are read the same way."""
    obj = rigs.build_mixamo_rig()
    pb = obj.pose.bones["mixamorig:Head"]
    for f in (2, 7, 15):
        pb.keyframe_insert("rotation_quaternion", frame=f)
    obj.pose.bones["mixamorig:Hips"].keyframe_insert("location", frame=30)
    action = anim_compat.current_action(obj)
    assert anim_compat.action_keyed_frames(action, obj) == [2, 7, 15, 30]
    assert anim_compat.action_keyed_frames(action, obj, ["mixamorig:Head"]) == [2, 7, 15]
    assert len(anim_compat.fcurves_for(action, obj)) == 4 + 3
