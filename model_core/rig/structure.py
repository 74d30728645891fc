"""The structural matcher: a humanoid's landmarks from its hierarchy and rest-pose geometry alone.

Used after the naming presets, for rigs nobody wrote a preset for (bones named `b00`..`b30`).
Steps:
1. Bones whose heads sit on their parent's head (CMU's LHipJoint/LeftShoulder stubs, the CC
   double hip, zero-length share/twist bones) are merged into one *junction*.
2. A junction is a *limb pair* when two of its branches are long (a quarter of the rig's size
   or more), of similar length, apart, and hold no limb pair themselves. The pair junction
   nearest the root is the legs' (pelvis side), the other one the arms' (chest).
3. Each limb follows its longest branch, so twist/roll helpers, end sites and control bones
   that hang off a limb are passed over (where Blender says which bones deform, only those
   are looked at). Up is from the feet to the chest; the knee
   and ankle, and the shoulder and elbow above the wrist (where the arm splits into
   fingers), are the chain joints whose segment lengths best fit human proportions, in any
   pose (which also tells a clavicle from an upper arm and skips twist segments).
4. Facing is the way the feet point; left is up x forward; each limb pair's side is the
   side its joints lie on. Fingers: the thumb is the finger starting nearest the wrist, then
   index, middle, ring and pinky by distance from the thumb.
What it cannot do: rigs whose limbs are not parented below the pelvis and chest (each limb
its own root), non-humanoids, and left/right on a rig without feet pointing anywhere
(it then assumes the axis convention: Z-up faces -Y, Y-up faces +Z).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .hierarchy import RigHierarchy
from .naming import FINGERS

COINCIDENT_FRACTION = 0.01  # of the rig's size: a head this near its parent's is the same joint
LONG_FRACTION = 0.25        # of the rig's size: a limb branch is at least this long
HELPER_RATIO = 2.5         # a main branch is this many times longer than a helper beside it
MAX_JUMP = 0.4             # a limb's first joint is at most this fraction of its length away
PAIR_RATIO = 0.7            # the shorter of a limb pair is at least this fraction of the longer
HAND_PER_ARM = 0.45         # a hand with fingers is at most this fraction of the arm above it
FINGER_RATIO = 0.5          # finger branches at a wrist are at least this fraction of the longest
SHIN_PER_THIGH = 1.0        # human proportions used to pick knee and ankle
FOOT_PER_SHIN = 0.45
FOREARM_PER_UPPER = 0.85    # human proportions used to pick shoulder and elbow
CLAVICLE_PER_UPPER = 0.6
MAX_ARM_COST = 0.5
MID_PLANE_FRACTION = 0.08   # of the rig's size: the chest is this near the legs' mid-plane
SPREAD_FRACTION = 0.12      # of the rig's size: the arms start at least this far apart sideways          # squared log-ratio misfit beyond which no arm is claimed


@dataclass(frozen=True)
class StructureMatch:
    """Landmarks found on a rig by structure, and the rig's axes."""

    landmarks: dict[str, tuple[str, bool]]              # "knee.L" -> (bone, at_tail)
    fingers: dict[tuple[str, str], tuple[str, ...]]      # ("left", "index") -> bones base..tip
    up: np.ndarray
    forward: np.ndarray
    left: np.ndarray


class _Tree:
    """The rig with coincident bones merged into junctions (each named by its top bone)."""

    def __init__(self, rig: RigHierarchy):
        self.rig = rig
        self.size = max(rig.height(), 1e-12)
        tol = COINCIDENT_FRACTION * self.size
        n = rig.num_bones
        heads, parents = rig.heads, rig.parents
        self.rep = list(range(n))
        for i in range(n):
            p = parents[i]
            if p >= 0 and np.linalg.norm(heads[i] - heads[p]) <= tol:
                self.rep[i] = self.rep[p]
        self.members: dict[int, list[int]] = {}
        for i in range(n):
            self.members.setdefault(self.rep[i], []).append(i)
        self.kids: dict[int, list[int]] = {r: [] for r in self.members}
        for r in self.members:
            if parents[r] >= 0:
                self.kids[self.rep[parents[r]]].append(r)
        self.reach: dict[int, float] = {}
        for r in sorted(self.members, reverse=True):  # children before parents
            best = max((self.dist_tail(m, r) for m in self.members[r]), default=0.0)
            for c in self.kids[r]:
                best = max(best, self.branch(r, c))
            self.reach[r] = best
        self.depth = {}
        for r in sorted(self.members):
            p = parents[r]
            self.depth[r] = 0 if p < 0 else self.depth[self.rep[p]] + 1

    def head(self, i: int) -> np.ndarray:
        return self.rig.heads[i]

    def dist_tail(self, m: int, r: int) -> float:
        if self.rig.tails is None:
            return 0.0
        return float(np.linalg.norm(self.rig.tails[m] - self.head(r)))

    def branch(self, r: int, c: int) -> float:
        """Length of the branch from junction r through its child junction c."""
        return float(np.linalg.norm(self.head(c) - self.head(r))) + self.reach[c]

    def is_end_site(self, r: int) -> bool:
        """A leaf that marks a point only (a BVH end site: no tails are known)."""
        return self.rig.tails is None and not self.rig.children(r)

    def chain(self, c: int) -> list[int]:
        """Junctions from c following the longest branch to a leaf."""
        out = [c]
        while self.kids[out[-1]]:
            r = out[-1]
            out.append(max(self.kids[r], key=lambda k: self.branch(r, k)))
        return out

    def subtree(self, r: int) -> list[int]:
        out, todo = [], [r]
        while todo:
            j = todo.pop()
            out.append(j)
            todo.extend(self.kids[j])
        return out

    def points(self, r: int) -> np.ndarray:
        """Every head and tail in junction r's subtree."""
        bones = [m for j in self.subtree(r) for m in self.members[j]]
        pts = self.rig.heads[bones]
        if self.rig.tails is not None:
            pts = np.concatenate([pts, self.rig.tails[bones]])
        return pts

    def is_ancestor(self, a: int, b: int) -> bool:
        """Bone a is b or one of b's ancestors (original hierarchy)."""
        while b >= 0:
            if b == a:
                return True
            b = self.rig.parents[b]
        return False

    def end_point(self, r: int) -> np.ndarray:
        """The farthest point a chain ending at junction r reaches (its tail where known)."""
        if self.rig.tails is not None:
            return self.rig.tails[r]
        return self.head(r)


def neck_starts_chest(neck_head, branch_head, arm_heads) -> bool:
    """Whether the chest top (where the neck and the clavicles start) is the neck bone's head
    (Mixamo, Rigify, CC, Unity-like rigs) rather than the head of the bone the arms hang from
    (rigs whose arm-carrying bone starts at the neck base): the one nearer the arms' starts."""
    arms = np.mean(np.asarray(arm_heads, dtype=np.float64), axis=0)
    return bool(np.linalg.norm(np.asarray(neck_head) - arms) < np.linalg.norm(np.asarray(branch_head) - arms))


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def _limb_like(t: _Tree, r: int, c: int) -> bool:
    """A long branch of three joints or more that starts near its junction (not a floating
    IK target or control bone parented to a root far away)."""
    length = t.branch(r, c)
    return (length >= LONG_FRACTION * t.size and len(t.chain(c)) >= 3
            and np.linalg.norm(t.head(c) - t.head(r)) <= MAX_JUMP * length)


def _limb_pairs(t: _Tree) -> dict[int, tuple[int, int]]:
    pairs: dict[int, tuple[int, int]] = {}
    holds: dict[int, bool] = {}
    for r in sorted(t.members, reverse=True):
        long = [c for c in t.kids[r] if _limb_like(t, r, c) and not holds[c]]
        best, best_score = None, -1.0
        for i, a in enumerate(long):
            for b in long[i + 1:]:
                la, lb = t.branch(r, a), t.branch(r, b)
                if min(la, lb) < PAIR_RATIO * max(la, lb):
                    continue
                apart = float(np.linalg.norm(t.points(a).mean(0) - t.points(b).mean(0)))
                if apart < 0.05 * t.size:  # a duplicate (IK/control) chain of the same limb
                    continue
                if apart > best_score:
                    best, best_score = (a, b), apart
        if best is not None:
            pairs[r] = best
        holds[r] = best is not None or any(holds[c] for c in t.kids[r])
    return pairs


def _pick_knee(pts: list[np.ndarray], lo: int, hi: int) -> int:
    """The chain index in (lo, hi) nearest half-way along the path from lo to hi."""
    cum = np.concatenate([[0.0], np.cumsum([np.linalg.norm(pts[i + 1] - pts[i])
                                            for i in range(len(pts) - 1)])])
    total = cum[hi] - cum[lo]
    return min(range(lo + 1, hi), key=lambda i: abs((cum[i] - cum[lo]) / max(total, 1e-12) - 0.5))


class _Matcher:
    def __init__(self, rig: RigHierarchy):
        self.t = _Tree(rig)
        self.rig = rig
        self.marks: dict[str, tuple[str, bool]] = {}
        self.fingers: dict[tuple[str, str], tuple[str, ...]] = {}

    def name(self, i: int) -> str:
        return self.rig.names[i]

    def mark(self, landmark: str, bone: int | None, at_tail: bool = False) -> None:
        if bone is not None:
            self.marks[landmark] = (self.name(bone), at_tail)

    def common_ancestor(self, bones: list[int]) -> int:
        """The deepest bone that is an ancestor of every bone given (original hierarchy)."""
        b = self.rig.parents[bones[0]]
        while b >= 0 and not all(self.t.is_ancestor(b, o) for o in bones):
            b = self.rig.parents[b]
        return b

    def member_parent(self, first: int, junction: int, others: list[int]) -> int | None:
        """The merged bone of `junction` that leads to chain start `first` alone (CMU stubs)."""
        p = self.rig.parents[first]
        if p < 0 or p == junction or self.t.rep[p] != junction:
            return None
        if any(self.t.is_ancestor(p, o) for o in others):
            return None
        return p

    def run(self) -> StructureMatch | None:
        t = self.t
        pairs = _limb_pairs(t)
        if len(pairs) < 2:
            return None
        legs_at = min(pairs, key=lambda r: (t.depth[r], -sum(t.branch(r, c) for c in pairs[r])))
        inside = {j for c in pairs[legs_at] for j in t.subtree(c)}
        legs = [t.chain(c) for c in pairs[legs_at]]
        # the arms' junction sits on the body's mid-plane and its pair lies on either side of it
        # (a limb whose hand bones were deleted leaves a "pair" of fingers off the mid-plane)
        lateral = _unit(t.head(legs[0][0]) - t.head(legs[1][0]))
        mid = 0.5 * (t.head(legs[0][0]) + t.head(legs[1][0]))

        def upper_pair(r: int) -> bool:
            a, b = (t.chain(c) for c in pairs[r])
            spread = max(abs(float((t.head(a[k]) - t.head(b[k])) @ lateral))
                         for k in range(min(3, len(a), len(b))))
            return (abs(float((t.head(r) - mid) @ lateral)) < MID_PLANE_FRACTION * t.size
                    and spread > SPREAD_FRACTION * t.size)

        rest = [r for r in pairs if r != legs_at and r not in inside and upper_pair(r)]
        if not rest:
            return None
        chest = min(rest, key=lambda r: t.depth[r])
        # the bone that carries both legs and the spine (the CC double hip: legs and spine on
        # two bones at one point; a root bone at the hips: the hips, not the root)
        pelvis = self.common_ancestor([legs[0][0], legs[1][0], chest])
        if pelvis < 0:
            return None
        arms = [t.chain(c) for c in pairs[chest]]
        up = _unit(t.head(chest) - np.mean([t.end_point(c[-1]) for c in legs], axis=0))
        leg_joints = [self.leg(c) for c in legs]
        if any(j is None for j in leg_joints):
            return None
        ankles = [c[j["ankle"]] for c, j in zip(legs, leg_joints)]
        up = _unit(t.head(chest) - np.mean([t.head(a) for a in ankles], axis=0))
        forward = self.facing(legs, leg_joints, up)
        left = _unit(np.cross(up, forward))

        self.mark("pelvis", pelvis)
        sides = self.sides(legs, t.head(pelvis), left)
        for k, side in enumerate(sides):
            chain, j = legs[k], leg_joints[k]
            other = legs[1 - k][0]
            self.mark(f"hip_joint.{side}", self.member_parent(chain[0], legs_at, [other, chest]))
            self.mark(f"upleg.{side}", chain[0])
            self.mark(f"knee.{side}", chain[j["knee"]])
            self.mark(f"ankle.{side}", chain[j["ankle"]])
            if j["toe"] is not None:
                self.mark(f"toe.{side}", chain[j["toe"]])
                self.mark(f"toe_end.{side}", chain[j["toe"]], True)

        chest_top = self.spine_and_head(pelvis, chest, arms, legs, up)
        top = t.head(chest_top if chest_top is not None else chest)
        for k, side in enumerate(self.sides(arms, t.head(chest), left)):
            self.arm(arms[k], arms[1 - k][0], chest, top, side, forward)
        return StructureMatch(self.marks, self.fingers, up, forward, left)

    # ---- legs -----------------------------------------------------------------------------
    def leg(self, chain: list[int]) -> dict | None:
        t = self.t
        pts = [t.head(r) for r in chain]
        joints = len(chain) - (1 if t.is_end_site(chain[-1]) else 0)
        if self.rig.tails is not None:
            pts.append(self.rig.tails[chain[-1]])
        if joints < 3:
            return None
        # knee and ankle by proportions, which hold in any pose: the shin about as long as the
        # thigh, the foot (ankle to toe tip) a fraction of the shin
        seg = [float(np.linalg.norm(pts[i + 1] - pts[i])) for i in range(len(pts) - 1)]
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        best, best_cost = None, np.inf
        for ankle in range(2, joints):
            foot = cum[-1] - cum[ankle]
            for knee in range(1, ankle):
                thigh = np.linalg.norm(pts[knee] - pts[0])
                shin = np.linalg.norm(pts[ankle] - pts[knee])
                if thigh < 1e-9 or shin < 1e-9:
                    continue
                cost = np.log(shin / thigh / SHIN_PER_THIGH) ** 2
                cost += 0.5 * np.log(max(foot, 0.05 * shin) / shin / FOOT_PER_SHIN) ** 2
                if cost < best_cost:
                    best, best_cost = (knee, ankle), cost
        if best is None:
            return None
        knee, ankle = best
        return {"knee": knee, "ankle": ankle,
                "toe": ankle + 1 if ankle + 1 < joints else None, "pts": pts}

    def facing(self, legs, leg_joints, up: np.ndarray) -> np.ndarray:
        t = self.t
        fwd = np.zeros(3)
        for chain, j in zip(legs, leg_joints):
            v = j["pts"][-1] - j["pts"][j["ankle"]]
            fwd += v - (v @ up) * up
        if np.linalg.norm(fwd) < 0.03 * t.size:  # no feet to go by: the axis convention
            axis = int(np.argmax(np.abs(up)))
            fwd = np.array([0.0, -1.0, 0.0]) if axis == 2 else np.array([0.0, 0.0, 1.0])
            if axis == 0:
                fwd = np.array([0.0, 0.0, 1.0])
            fwd = fwd - (fwd @ up) * up
        return _unit(fwd)

    def sides(self, chains, origin: np.ndarray, left: np.ndarray) -> list[str]:
        """Which of a limb pair is left: by where each limb starts (feet and hands may cross)."""
        lat = [float((self.t.head(c[0]) - origin) @ left) for c in chains]
        return ["L", "R"] if lat[0] >= lat[1] else ["R", "L"]

    # ---- spine, neck, head ----------------------------------------------------------------
    def spine_and_head(self, pelvis, chest, arms, legs, up) -> int | None:
        t = self.t
        arm_starts = [a[0] for a in arms]
        necks = [c for c in t.kids[chest] if c not in arm_starts]
        neck_chain: list[int] = []
        head = None
        if necks:
            base = float(t.head(chest) @ up)
            n = max(necks, key=lambda c: float((t.points(c) @ up).max()))
            if float((t.points(n) @ up).max()) > base:
                neck_chain = [n]
                while (nxt := self.main_child(neck_chain[-1])) is not None:
                    neck_chain.append(nxt)
                last = neck_chain[-1]
                if t.kids[last]:          # the head branches into jaw, eyes, ...
                    head = last
                elif t.is_end_site(last) or self.end_bone(neck_chain):
                    head = neck_chain[-2] if len(neck_chain) > 1 else None
                    neck_chain = neck_chain[:-1]
                else:
                    head = last
        chest_top = chest
        if neck_chain:
            first = neck_chain[0]
            stub = self.member_parent(first, chest, arm_starts)
            if stub is not None:                         # CMU: Neck sits on Spine1
                self.mark("neck", stub)
            elif head is not None and head != first:
                # the chest top is where the neck and the clavicles start: the neck bone's head
                # (Mixamo, Rigify, CC) or the head of the bone the clavicles hang from
                if neck_starts_chest(t.head(first), t.head(chest), [t.head(a) for a in arm_starts]):
                    chest_top = first
        # the spine: bones from the pelvis up to the chest top
        path, b = [], chest
        while b != pelvis and b >= 0:
            path.append(b)
            b = self.rig.parents[b]
        path.reverse()
        if path and t.rep[path[0]] == pelvis and not any(t.is_ancestor(path[0], c[0]) for c in legs):
            self.mark("spine_base", path[0])
        spine = [b for b in path if t.rep[b] == b and b != chest_top]
        self.assign_spine(spine, pelvis, chest_top)
        self.mark("chest_top", chest_top)
        if head is not None:
            self.mark("head", head)
            self.mark("head_end", head, True)
            if chest_top in neck_chain:
                mid = neck_chain[neck_chain.index(chest_top) + 1:neck_chain.index(head)]
            else:
                mid = neck_chain[:neck_chain.index(head)] if head in neck_chain else []
            if mid:
                pts = [t.head(chest_top)] + [t.head(m) for m in mid] + [t.head(head)]
                self.mark("neck_mid", mid[_pick_knee(pts, 0, len(pts) - 1) - 1])
        return chest_top

    def main_child(self, r: int) -> int | None:
        """The child junction the neck goes on through: the only one, or one far longer than
        the others (helpers); None at a leaf or where the head branches into jaw, eyes, ..."""
        kids = sorted(self.t.kids[r], key=lambda c: -self.t.branch(r, c))
        if not kids:
            return None
        if len(kids) == 1 or self.t.branch(r, kids[0]) >= HELPER_RATIO * self.t.branch(r, kids[1]):
            return kids[0]
        return None

    def end_bone(self, chain: list[int]) -> bool:
        """A leaf bone much shorter than the step to it (Mixamo's HeadTop_End)."""
        if self.rig.tails is None or len(chain) < 2:
            return False
        last, prev = chain[-1], chain[-2]
        tail = float(np.linalg.norm(self.rig.tails[last] - self.t.head(last)))
        step = float(np.linalg.norm(self.t.head(last) - self.t.head(prev)))
        return tail < 0.5 * step

    def assign_spine(self, spine: list[int], pelvis: int, top: int) -> None:
        t = self.t
        if not spine:
            return
        if len(spine) == 3:
            for lm, b in zip(("spine_low", "spine_mid", "spine_upper"), spine):
                self.mark(lm, b)
            return
        pts = [t.head(pelvis)] + [t.head(b) for b in spine] + [t.head(top)]
        mid = _pick_knee(pts, 0, len(pts) - 1) - 1
        self.mark("spine_mid", spine[mid])
        if len(spine) >= 4:
            self.mark("spine_low", spine[0])
            self.mark("spine_upper", spine[-1])
        elif len(spine) == 2:
            self.mark("spine_upper" if mid == 0 else "spine_low", spine[1 - mid])

    # ---- arms and fingers -----------------------------------------------------------------
    def arm(self, chain, other_start, chest, top, side, forward) -> None:
        t = self.t
        joints = len(chain) - (1 if t.is_end_site(chain[-1]) else 0)
        wrist = joints - 1
        path = 0.0
        for i in range(1, joints):
            path += float(np.linalg.norm(t.head(chain[i]) - t.head(chain[i - 1])))
            if i < 2 or t.reach[chain[i]] > HAND_PER_ARM * path:  # what hangs on is no hand
                continue
            if len(self.finger_branches(chain[i])) >= 2:
                wrist = i
                break
        if wrist < 1:
            return
        best, best_cost = None, np.inf
        for s in range(wrist):
            for e in range(s + 1, wrist):
                lu = np.linalg.norm(t.head(chain[e]) - t.head(chain[s]))
                lf = np.linalg.norm(t.head(chain[wrist]) - t.head(chain[e]))
                lc = np.linalg.norm(t.head(chain[s]) - top)
                if lu < 1e-9 or lf < 1e-9:
                    continue
                cost = np.log(lf / lu / FOREARM_PER_UPPER) ** 2
                cost += np.log(max(lc, 1e-3 * t.size) / lu / CLAVICLE_PER_UPPER) ** 2
                if cost < best_cost:
                    best, best_cost = (s, e), cost
        if best is None or best_cost > MAX_ARM_COST:
            return
        s, e = best
        clav = chain[s - 1] if s >= 1 else self.member_parent(chain[0], chest, [other_start])
        self.mark(f"clavicle.{side}", clav)
        self.mark(f"arm.{side}", chain[s])
        self.mark(f"elbow.{side}", chain[e])
        self.mark(f"wrist.{side}", chain[wrist])
        self.hand(chain[wrist], side)

    def finger_branches(self, w: int) -> list[list[int]]:
        """Bone lists (base first) of the branches at junction w long enough to be fingers."""
        t = self.t
        found = []
        for c in t.kids[w]:
            first = self.rig.parents[c]
            lead = [first] if first != w and t.rep[first] == w else []
            if lead and any(t.is_ancestor(first, o) for o in t.kids[w] if o != c):
                lead = []
            found.append((t.branch(w, c), lead + t.chain(c)))
        if self.rig.tails is not None:
            for m in t.members[w]:
                if m != w and not self.rig.children(m):
                    found.append((t.dist_tail(m, w), [m]))
        if not found:
            return []
        longest = max(length for length, _ in found)
        return [bones for length, bones in found
                if length >= FINGER_RATIO * longest and length > 1e-9]

    def hand(self, w: int, side: str) -> None:
        t = self.t
        fingers = []
        for bones in self.finger_branches(w):
            if t.is_end_site(bones[-1]):
                bones = bones[:-1]
            if not bones:
                continue
            pts = [t.head(b) for b in bones] + [t.end_point(bones[-1])]
            length = sum(float(np.linalg.norm(pts[i + 1] - pts[i])) for i in range(len(pts) - 1))
            if len(bones) >= 2 and np.linalg.norm(t.head(bones[0]) - t.head(w)) < 0.25 * length:
                bones = bones[1:]  # a palm/metacarpal bone starting at the wrist
            fingers.append(bones[:3])  # phalanges; a 4th bone (Mixamo's Index4) is the tip
        if not fingers:
            return
        names = {}
        if len(fingers) == 1:
            names["index"] = fingers[0]
        else:
            thumb = min(fingers, key=lambda b: float(np.linalg.norm(t.head(b[0]) - t.head(w))))
            others = sorted((f for f in fingers if f is not thumb),
                            key=lambda b: float(np.linalg.norm(t.head(b[0]) - t.head(thumb[0]))))
            names["thumb"] = thumb
            for finger, bones in zip(FINGERS[1:], others):
                names[finger] = bones
        long_side = "left" if side == "L" else "right"
        for finger, bones in names.items():
            for k, b in enumerate(bones, 1):
                self.mark(f"{finger}{k}.{side}", b)
            self.mark(f"{finger}_tip.{side}", bones[-1], True)
            self.fingers[(long_side, finger)] = tuple(self.name(b) for b in bones)


def match_structure(rig: RigHierarchy) -> StructureMatch | None:
    """Landmarks of a humanoid rig from its hierarchy and rest pose; None if no humanoid is found."""
    if rig.deform is not None and sum(rig.deform) >= 8:
        rig = rig.deforming()  # IK targets, poles and control chains are passed over
    if rig.num_bones < 8:
        return None
    return _Matcher(rig).run()
