"""Baking model joint positions into a NEW action on a rig (retarget + bulk F-curve writes).

`bake_reaction` never edits an existing action, never assigns the new one (the caller
decides, see `assign_result`) and never changes a bone's rotation_mode, so the rig's other
actions play as before. It keys, over the whole range, every mapped bone, every finger
chain bone and every bone between them and the root, in each bone's own rotation mode
(rotation_quaternion, rotation_euler in the bone's order, or rotation_axis_angle; location
and scale held at rest on two keys so the action does not inherit stale channels), plus the
root bone's location.
"""
from __future__ import annotations

import bpy
import numpy as np
from model_core import rotations as _rotations
from model_core.rig.rest import RigRest
from model_core.rig.retarget import bone_joint_array, retarget
from model_core.skeleton import Skeleton

from .anim_compat import assign_action, current_action, new_action_for, new_fcurve
from .rig_mapping import MappingError, RigMapping, bone_names_parent_first, finger_chains


def rig_rest(obj) -> RigRest:
    """The armature's rest pose in armature space, bones ordered parents first."""
    names = bone_names_parent_first(obj)
    bones = obj.data.bones
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([index[bones[n].parent.name] if bones[n].parent else -1 for n in names],
                       dtype=np.int64)
    heads = np.array([bones[n].head_local for n in names], dtype=np.float64)
    tails = np.array([bones[n].tail_local for n in names], dtype=np.float64)
    rots = np.array([np.array(bones[n].matrix_local, dtype=np.float64)[:3, :3] for n in names])
    # matrix_local can carry float32 noise; re-orthonormalize (polar decomposition via SVD)
    u, _, vt = np.linalg.svd(rots)
    rots = u @ vt
    return RigRest(bone_names=names, parents=parents, heads=heads, tails=tails,
                   rest_rotations=rots)


def keyed_bones(rest: RigRest, bone_joint: np.ndarray, chains) -> list[int]:
    """Mapped bones, finger bones and all their ancestors, parents first."""
    keep = set(np.flatnonzero(bone_joint >= 0).tolist())
    keep |= {b for c in chains for b in c.bones}
    for b in list(keep):
        p = int(rest.parents[b])
        while p >= 0 and p not in keep:
            keep.add(p)
            p = int(rest.parents[p])
    return sorted(keep)


def _write_curve(action, obj, path: str, index: int, group: str, frames: np.ndarray,
                 values: np.ndarray) -> None:
    fc = new_fcurve(action, obj, path, index, group)
    kp = fc.keyframe_points
    kp.add(len(frames))
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2], co[1::2] = frames, values
    kp.foreach_set("co", co)
    fc.update()


def bake_reaction(obj, joints_world: np.ndarray, mapping: RigMapping, skeleton: Skeleton,
                  frame_start: int, action_name: str) -> bpy.types.Action:
    """Retarget (F, J, 3) Blender-world joints at frames frame_start.. into a new action."""
    if obj is None or obj.type != "ARMATURE":
        raise MappingError(f"{getattr(obj, 'name', obj)!r} is not an armature object")
    joints_world = np.asarray(joints_world, dtype=np.float64)
    if joints_world.ndim != 3 or joints_world.shape[1:] != (skeleton.num_joints, 3):
        raise ValueError(f"joints must have shape (frames, {skeleton.num_joints}, 3) for skeleton "
                         f"{skeleton.name!r}; got {joints_world.shape}")
    if joints_world.shape[0] == 0:
        raise ValueError("nothing to bake: the joint tracks have no frames")
    rest = rig_rest(obj)
    # the evaluated object: obj.matrix_world is stale right after a script edits transforms
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mw = np.array(obj.evaluated_get(depsgraph).matrix_world, dtype=np.float64)
    inv = np.linalg.inv(mw)
    joints_arm = joints_world @ inv[:3, :3].T + inv[:3, 3]
    up = inv[:3, :3] @ np.array([0.0, 0.0, 1.0])
    chains = finger_chains(obj, mapping)
    bone_joint = bone_joint_array(rest, mapping, skeleton)
    result = retarget(rest, bone_joint, joints_arm, skeleton, fingers=chains,
                      up=up / np.linalg.norm(up))

    n = joints_world.shape[0]
    frames = float(frame_start) + np.arange(n, dtype=np.float64)
    ends = np.array([frames[0], frames[-1]]) if n > 1 else frames[:1]
    action = new_action_for(obj, action_name)
    try:
        bones = keyed_bones(rest, bone_joint, chains)
        for b, (path, values) in zip(bones, _rotation_channels(obj, rest, bones, result.rotations)):
            name = rest.bone_names[b]
            prefix = f'pose.bones["{_escape(name)}"]'
            for i in range(values.shape[1]):
                _write_curve(action, obj, prefix + path, i, name, frames, values[:, i])
            if b == result.root_index:
                for i in range(3):
                    _write_curve(action, obj, prefix + ".location", i, name, frames,
                                 result.root_location[:, i])
            else:
                for i in range(3):
                    _write_curve(action, obj, prefix + ".location", i, name, ends,
                                 np.zeros(len(ends)))
            for i in range(3):
                _write_curve(action, obj, prefix + ".scale", i, name, ends, np.ones(len(ends)))
    except Exception:
        bpy.data.actions.remove(action)
        raise
    action["remos_height_scale"] = float(result.height_scale)
    return action


def _rotation_channels(obj, rest: RigRest, bones: list[int], rotations: np.ndarray) -> list:
    """(data path suffix, (N, C) values) per bone in `bones`, in the pose bone's rotation mode.

    Bones sharing a mode are converted together (quaternions (N, B, 4) along time)."""
    modes = [obj.pose.bones[rest.bone_names[b]].rotation_mode for b in bones]
    out: list = [None] * len(bones)
    for mode in set(modes):
        at = [k for k, m in enumerate(modes) if m == mode]
        q = rotations[:, [bones[k] for k in at]]
        if mode == "QUATERNION":
            path, values = ".rotation_quaternion", q
        elif mode == "AXIS_ANGLE":
            path, values = ".rotation_axis_angle", _rotations.quaternion_to_axis_angle(q)
        else:  # one of Blender's six Euler orders
            path, values = ".rotation_euler", _rotations.quaternion_to_euler(q, mode)
        for col, k in enumerate(at):
            out[k] = (path, values[:, col])
    return out


def _escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def assign_result(obj, action: bpy.types.Action, keep_previous: bool = True):
    """Assign a baked action; the previous one keeps a fake user so it survives saving."""
    previous = current_action(obj)
    if keep_previous and previous is not None and previous != action:
        previous.use_fake_user = True
    assign_action(obj, action)
    return previous
