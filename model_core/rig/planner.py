"""The static retarget plan: for each rig bone, what it aims at and what fixes its twist.

Built once per rig, mapping and model topology (see `retarget` for the rules it encodes).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..skeleton import Skeleton
from .rest import SIDES, FingerChain, RigRest
from ..rotations import sin_between

COINCIDENT_FRACTION = 0.02  # of the model leg length: a joint nearer its parent is "on" it
LIMB_BEND_RAMP = (np.sin(np.radians(10.0)), np.sin(np.radians(25.0)))  # sin(bend): plane twist fades in
REST_BEND_MIN = np.sin(np.radians(2.0))  # a rest limb bent less than this counts as straight
SECONDARY_RAMP = (0.05, 0.2)  # sin(angle primary, secondary): two-vector twist fades in
LINK_ALONG_DEGREES = 30.0  # an unmapped link this near its parent's axis holds no girdle of its own
LINK_ALONG_SIN = np.sin(np.radians(LINK_ALONG_DEGREES))


@dataclass
class Aim:
    """One aim: a rest vector and the model joint pairs whose direction it should take."""

    rest: np.ndarray                  # rest vector (3,) in armature space
    pairs: tuple[tuple[int, int], ...]  # (a, b): target J[b] - J[a]; two = cross; none = parent
    ramp: tuple[float, float] = (0.0, 0.0)
    from_head: bool = False           # one pair (b, b): the target is J[b] minus the bone's posed head


@dataclass
class BonePlan:
    """A bone's primary aim (swing) and optional secondary aim (twist)."""

    primary: Aim
    secondary: Aim | None = None
    aim_bone: int = -1  # rig bone whose head the primary points at (-1: own tail or finger)


def aim_target(joints: np.ndarray, aim: Aim, head: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) target direction of an aim in the model joints (a cross product for two pairs);
    an aim `from_head` points from the bone's posed head (N, 3) to its joint."""
    if aim.from_head:
        return joints[:, aim.pairs[0][1]] - head
    vecs = [joints[:, b] - joints[:, a] for a, b in aim.pairs]
    return vecs[0] if len(vecs) == 1 else np.cross(vecs[0], vecs[1])


class ModelTopology:
    """Model-side topology with the coincident joints found in the data."""

    def __init__(self, skeleton: Skeleton, joints: np.ndarray, tol: float | None):
        self.skel = skeleton
        self.parents = np.asarray(skeleton.parents)
        j = skeleton.num_joints
        self.children = [[] for _ in range(j)]
        for c, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(c)
        self.ancestors = []
        for c in range(j):
            p = self.parents[c]
            self.ancestors.append((self.ancestors[p] | {p}) if p >= 0 else set())
        self.subtree = np.ones(j, dtype=np.int64)
        for c in range(j - 1, 0, -1):
            self.subtree[self.parents[c]] += self.subtree[c]
        self.legs = [self._leg(side) for side in SIDES]
        self.leg_length = self._leg_lengths(joints)
        if tol is None:
            legs = [x for x in self.leg_length if x is not None]
            if legs:
                tol = COINCIDENT_FRACTION * float(np.mean(legs))
            else:
                extent = np.median(np.ptp(joints, axis=1).max(axis=-1))
                tol = 0.01 * float(extent)
        self.tol = tol
        bone = np.linalg.norm(joints[:, 1:] - joints[:, self.parents[1:]], axis=-1)
        self.coincident = np.concatenate([[False], np.median(bone, axis=0) <= tol])
        self.chest = self._lca(skeleton.index(skeleton.left_shoulder),
                               skeleton.index(skeleton.right_shoulder))

    def _lca(self, a: int, b: int) -> int:
        common = (self.ancestors[a] | {a}) & (self.ancestors[b] | {b})
        return max(common)

    def _leg(self, side: str) -> list[int] | None:
        hip = self.skel.index(self.skel.left_hip if side == "left" else self.skel.right_hip)
        best = None
        for foot in self.skel.feet:
            f = self.skel.index(foot)
            if hip in self.ancestors[f]:
                path = [f]
                while path[-1] != hip:
                    path.append(int(self.parents[path[-1]]))
                if best is None or len(path) < len(best):
                    best = path[::-1]
        return best

    def _leg_lengths(self, joints: np.ndarray) -> list[float | None]:
        out = []
        for path in self.legs:
            if path is None:
                out.append(None)
                continue
            seg = np.linalg.norm(np.diff(joints[:, path], axis=1), axis=-1).sum(axis=1)
            out.append(float(np.median(seg)))
        return out

    def effective_children(self, j: int) -> list[int]:
        """Children of j, each coincident child replaced by its own effective children."""
        out = []
        for c in self.children[j]:
            out.extend(self.effective_children(c) if self.coincident[c] else [c])
        return out

    def primary_child(self, j: int) -> int | None:
        """The child joint a bone at j aims at (spine up from the hips, neck from the chest)."""
        kids = self.effective_children(j)
        if self.skel.joint_names[j] in (self.skel.left_wrist, self.skel.right_wrist):
            side = "left" if self.skel.joint_names[j] == self.skel.left_wrist else "right"
            idx = hand_joints(self.skel, side)[0]
            if idx is not None and j in self.ancestors[idx]:
                return idx
        if not kids:
            return None
        toward_chest = [k for k in kids if k == self.chest or k in self.ancestors[self.chest]]
        if toward_chest:
            return toward_chest[0]
        if j == self.chest:
            shoulders = {self.skel.index(self.skel.left_shoulder),
                         self.skel.index(self.skel.right_shoulder)}
            kids = [k for k in kids if not any(k == s or k in self.ancestors[s] for s in shoulders)]
            if not kids:
                return None
        return max(kids, key=lambda k: self.subtree[k])  # first of the largest subtrees

    def primary_path(self, j: int) -> list[int]:
        path, k = [], self.primary_child(j)
        while k is not None:
            path.append(k)
            k = self.primary_child(k)
        return path


def _side_prefix(side: str) -> tuple[str, str]:
    return ("Left", "L") if side == "left" else ("Right", "R")


def hand_joints(skel: Skeleton, side: str) -> tuple[int | None, list[int]]:
    """(index base joint, thumb joints nearest the wrist first) of one hand, by name."""
    full, short = _side_prefix(side)
    names = skel.joint_names
    index = f"{full}HandIndex1" if f"{full}HandIndex1" in names else None
    thumbs = [n for n in (f"{full}HandThumb1", f"{full}HandThumbEnd", f"{full}HandThumb3End", f"{short}ThumbEnd")
              if n in names]
    return (skel.index(index) if index else None), [skel.index(n) for n in thumbs]


def finger_direction_joints(skel: Skeleton, side: str, finger: str) -> tuple[int, int] | None:
    """Model joints (from, to) whose direction a finger chain follows; None without hands."""
    full, short = _side_prefix(side)
    names = skel.joint_names
    base = f"{full}Hand{finger.capitalize()}"
    for end in (f"{base}End", f"{base}3End"):  # remocap names the end site after the third joint
        if base + "1" in names and end in names:
            return skel.index(base + "1"), skel.index(end)
    if finger == "thumb":
        if f"{short}ThumbEnd" in names:
            wrist = skel.left_wrist if side == "left" else skel.right_wrist
            return skel.index(wrist), skel.index(f"{short}ThumbEnd")
        return None
    index = (f"{full}HandIndex1", f"{full}HandIndex1End")
    if all(n in names for n in index):
        return skel.index(index[0]), skel.index(index[1])
    return None


class Planner:
    """Builds the per-bone plans from the rig rest pose, the mapping and the model topology."""

    def __init__(self, rest: RigRest, bone_joint: np.ndarray, model: ModelTopology,
                 fingers: Sequence[FingerChain]):
        self.rest, self.map, self.model = rest, bone_joint, model
        b = rest.num_bones
        self.ancestors: list[set[int]] = []
        depth = np.zeros(b, dtype=np.int64)
        for i, p in enumerate(rest.parents):
            self.ancestors.append((self.ancestors[p] | {p}) if p >= 0 else set())
            depth[i] = depth[p] + 1 if p >= 0 else 0
        self.depth = depth
        self.by_joint: dict[int, list[int]] = {}
        for i, j in enumerate(bone_joint):
            if j >= 0:
                self.by_joint.setdefault(int(j), []).append(i)
        self.chains = {(c.side, c.finger): c for c in fingers}
        extent = np.ptp(np.concatenate([rest.heads, rest.tails]), axis=0).max()
        self.eps = 1e-6 * max(float(extent), 1e-12)

    def bone_for(self, k: int, under: int | None) -> int:
        """Rig bone mapped to joint k, nearest descendant of `under` first, then any."""
        cands = self.by_joint.get(k, [])
        below = [c for c in cands if under is not None and under in self.ancestors[c]]
        pick = below or cands
        return min(pick, key=lambda c: self.depth[c]) if pick else -1

    def vec(self, b: int, point: np.ndarray) -> np.ndarray | None:
        v = point - self.rest.heads[b]
        return v if np.linalg.norm(v) > self.eps else None

    def aim(self, b: int, j: int) -> tuple[Aim, int] | None:
        path = self.model.primary_path(j)
        for k in path:
            c = self.bone_for(k, b)
            v = None if c < 0 else self.vec(b, self.rest.heads[c])
            if v is not None:
                return Aim(v, ((j, k),)), c
        if path:
            return Aim(self.rest.tails[b] - self.rest.heads[b], ((j, path[0]),)), -1
        return None

    def plans(self) -> list[BonePlan | None]:
        rest, model, skel = self.rest, self.model, self.model.skel
        out: list[BonePlan | None] = [None] * rest.num_bones
        for b, j in enumerate(self.map):
            if j >= 0:
                found = self.aim(b, int(j))
                if found is not None:
                    out[b] = BonePlan(found[0], aim_bone=found[1])
        root = skel.index(skel.root)
        lhip, rhip = skel.index(skel.left_hip), skel.index(skel.right_hip)
        lsh, rsh = (self._shoulder_joint(skel.index(n))
                    for n in (skel.left_shoulder, skel.right_shoulder))
        upper = {skel.index(skel.left_arm[0]), skel.index(skel.right_arm[0]), lhip, rhip}
        wrists = {skel.index(skel.left_wrist): "left", skel.index(skel.right_wrist): "right"}
        for b, j in enumerate(self.map):
            j = int(j)
            if j < 0:
                continue
            if j in (root, model.chest):
                line = (lhip, rhip) if j == root else (lsh, rsh)
                self._add_line(out, b, line)
            elif j in wrists:
                self._plan_wrist(out, b, j, wrists[j])
            elif j in upper and out[b] is not None and out[b].aim_bone >= 0:
                self._add_plane(out, b)
        self._plan_arm_branch(out, (lsh, rsh))
        self._plan_links(out)
        self._plan_fingers(out)
        return out

    def _plan_links(self, out: list) -> None:
        """An unmapped bone that carries exactly one mapped bone below it, lies on no mapped
        bone's aim, and whose rest vector to that child runs along its parent bone (within
        LINK_ALONG_DEGREES: a rest pose that stacks every bone along one axis, as a Character
        Creator BVH's all-zero pose does, holds no shoulder girdle) turns that vector toward the
        child's joint from where its own head is posed, so the child's head lands on its joint
        as far as the bone's length allows instead of where that rest pose carries it. A link
        across its parent (a Mixamo or Rigify clavicle in a T- or A-pose) keeps the rest pose's
        girdle: it stays rigid with its parent."""
        rest, nb = self.rest, self.rest.num_bones
        root = self.bone_for(self.model.skel.index(self.model.skel.root), None)
        on_aim = set()
        for b, plan in enumerate(out):
            if plan is not None and plan.aim_bone >= 0:
                c = int(rest.parents[plan.aim_bone])
                while c >= 0 and c != b:
                    on_aim.add(c)
                    c = int(rest.parents[c])
        below: list[list[int]] = [[] for _ in range(nb)]  # nearest mapped bones under each bone
        for c in range(nb - 1, -1, -1):
            p = int(rest.parents[c])
            if p >= 0:
                below[p].extend([c] if self.map[c] >= 0 else below[c])
        for u in range(nb):
            if (self.map[u] >= 0 or out[u] is not None or u in on_aim or len(below[u]) != 1
                    or root < 0 or root not in self.ancestors[u]):
                continue
            c = below[u][0]
            v = self.vec(u, rest.heads[c])
            p = int(rest.parents[u])
            if v is None or p < 0 or sin_between(v, rest.tails[p] - rest.heads[p]) > LINK_ALONG_SIN or (
                    v @ (rest.tails[p] - rest.heads[p]) <= 0):
                continue
            out[u] = BonePlan(Aim(v, ((int(self.map[c]), int(self.map[c])),), from_head=True), aim_bone=c)

    def _shoulder_joint(self, shoulder: int) -> int:
        """The first joint from the chest toward `shoulder` that is off its parent and has a
        bone (ReMoCap: the clavicle, which the chest carries rigidly; CMU: the upper arm)."""
        path, k = [], shoulder
        while k >= 0 and k != self.model.chest:
            path.append(k)
            k = int(self.model.parents[k])
        for k in reversed(path):
            if not self.model.coincident[k] and self.bone_for(k, None) >= 0:
                return k
        return shoulder

    def _plan_arm_branch(self, out: list, line: tuple[int, int]) -> None:
        """Shoulder-line twist on the rig bone the arm chains hang from, where that is not the
        bone mapped to the model chest or one below it: Mixamo Spine2 under Neck = the CMU
        Spine1, or no bone mapped to the chest at all (ReMoCap Spine3). Unmapped, it keeps its
        parent's aim and turns about its axis to the first mapped bone on the way up to the
        chest, so that bone's head stays put. (The hips need no such step: the root moves the
        bone mapped to the model root, so legs hang from it or below and follow its twist.)"""
        chest = self.bone_for(self.model.chest, None)
        root = self.bone_for(self.model.skel.index(self.model.skel.root), None)
        l, r = (self.bone_for(k, None) for k in line)
        if min(l, r) < 0:
            return
        common = (self.ancestors[l] | {l}) & (self.ancestors[r] | {r})
        branch = max(common, key=lambda c: self.depth[c]) if common else -1
        if branch < 0 or root not in self.ancestors[branch]:
            return  # never turn the hips by the shoulder line
        if chest >= 0 and (branch == chest or chest in self.ancestors[branch]):
            return  # arms on the chest bone or below it follow its twist already
        if out[branch] is None:  # unmapped: keep the parent's aim, take only the twist
            axis, k = None, chest
            while chest >= 0 and k != branch and k >= 0:
                if self.map[k] >= 0:
                    axis = self.vec(branch, self.rest.heads[k])
                k = int(self.rest.parents[k])
            if k != branch or axis is None:  # no mapped bone above it on the way to the chest
                axis = self.rest.tails[branch] - self.rest.heads[branch]
            out[branch] = BonePlan(Aim(axis, ()))
        self._add_line(out, branch, line)

    def _add_line(self, out: list, b: int, line: tuple[int, int]) -> None:
        l, r = (self.bone_for(k, None) for k in line)
        if l < 0 or r < 0:
            return
        rest_line = self.rest.heads[l] - self.rest.heads[r]
        aim = Aim(rest_line, ((line[1], line[0]),), SECONDARY_RAMP)
        if out[b] is None:  # nothing to aim at (e.g. a chest without neck joint): the line leads
            out[b] = BonePlan(aim)
        elif sin_between(out[b].primary.rest, rest_line) > SECONDARY_RAMP[1]:
            out[b].secondary = aim

    def _add_plane(self, out: list, b: int) -> None:
        c = out[b].aim_bone
        if out[c] is None:
            return
        first, second = out[b].primary, out[c].primary
        if sin_between(first.rest, second.rest) < REST_BEND_MIN:
            return  # straight rest limb: minimal swing
        normal = np.cross(first.rest, second.rest)
        out[b].secondary = Aim(normal, first.pairs + second.pairs, LIMB_BEND_RAMP)

    def _plan_wrist(self, out: list, b: int, j: int, side: str) -> None:
        index, thumbs = hand_joints(self.model.skel, side)
        if index is None:
            return
        point = None
        c = self.bone_for(index, b)
        if c >= 0:
            point = self.rest.heads[c]
        elif (side, "index") in self.chains:
            point = self.rest.heads[self.chains[(side, "index")].bones[0]]
        v = None if point is None else self.vec(b, point)
        if v is None:
            v = self.rest.tails[b] - self.rest.heads[b]
        out[b] = BonePlan(Aim(v, ((j, index),)), aim_bone=c)
        thumbs = [t for t in thumbs if not self.model.coincident[t]]
        if not thumbs:
            return
        t = thumbs[0]
        point = None
        c = self.bone_for(t, b)
        chain = self.chains.get((side, "thumb"))
        if c >= 0:
            point = self.rest.heads[c]
        elif chain is not None:
            is_base = self.model.skel.joint_names[t].endswith("1")
            point = self.rest.heads[chain.bones[0]] if is_base else self.rest.tails[chain.bones[-1]]
        v = None if point is None else self.vec(b, point)
        if v is not None and sin_between(out[b].primary.rest, v) > SECONDARY_RAMP[1]:
            out[b].secondary = Aim(v, ((j, t),), SECONDARY_RAMP)

    def _plan_fingers(self, out: list) -> None:
        rest = self.rest
        for chain in self.chains.values():
            pair = finger_direction_joints(self.model.skel, chain.side, chain.finger)
            if pair is None:
                continue  # the model has no joints for this finger: keep the rest pose
            for i, b in enumerate(chain.bones):
                v = None
                if i + 1 < len(chain.bones):
                    nxt = chain.bones[i + 1]
                    if b in self.ancestors[nxt]:
                        v = self.vec(b, rest.heads[nxt])
                if v is None:
                    v = rest.tails[b] - rest.heads[b]
                out[b] = BonePlan(Aim(v, (pair,)))
