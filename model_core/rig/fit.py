"""Fitting generated joints to a rig's proportions (pure numpy).

Baking turns joint positions into bone rotations, so the rig's own segment lengths decide
where its joints land. Giving the baker joints that already have the rig's lengths (and hit
the pins and keys) makes what is baked what was asked for: pinned joints and keyed poses
come out exactly instead of being off by the model-vs-rig proportion difference. The rig's own
hip and shoulder girdles are kept (a motion skeleton whose hips or clavicles sit elsewhere would
otherwise hang the rig's legs or arms from points its pelvis and chest cannot reach), and the
ankles keep the motion's floor-plane paths, so planted feet stay planted.
"""
from __future__ import annotations

import numpy as np

from ..skeleton import Skeleton


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-9, v / np.maximum(n, 1e-12), fallback)


def _legs(skeleton: Skeleton) -> list[list[int]]:
    """Joint paths hip -> nearest foot joint, for each side that has one."""
    parents = skeleton.parents
    legs = []
    for hip in (skeleton.index(skeleton.left_hip), skeleton.index(skeleton.right_hip)):
        best = None
        for foot in skeleton.feet:
            path = [skeleton.index(foot)]
            while path[-1] > hip:
                path.append(parents[path[-1]])
            if path[-1] == hip and (best is None or len(path) < len(best)):
                best = path[::-1]
        if best is not None:
            legs.append(best)
    return legs


def body_height(points: np.ndarray, skeleton: Skeleton) -> float:
    """Standing height (points' units) of one pose (J, 3): the longer leg chain plus the longest
    chain from the root up that is neither a leg nor an arm. It does not depend on the pose;
    it leaves out the head's top above the highest joint."""
    points = np.asarray(points, dtype=np.float64)
    parents = skeleton.parents
    limbs = {skeleton.index(n) for n in (skeleton.left_hip, skeleton.right_hip,
                                         skeleton.left_shoulder, skeleton.right_shoulder)}
    along = np.zeros(len(parents))
    in_limb = np.zeros(len(parents), dtype=bool)
    for j in range(1, len(parents)):
        p = parents[j]
        along[j] = along[p] + np.linalg.norm(points[j] - points[p])
        in_limb[j] = in_limb[p] or j in limbs
    trunk = float(along[~in_limb].max())
    legs = [float(np.linalg.norm(np.diff(points[path], axis=0), axis=-1).sum()) for path in _legs(skeleton)]
    return trunk + max(legs, default=0.0)


# an ankle keeps the motion's floor-plane path where the rig's leg would shift it by less than the
# first share of the leg's reach (thigh + shin), fading out by the second
ANKLE_PATH_FADE = (0.5, 1.0)
# the shoulder girdle: how far the clavicles lift with the arm (an arm raised past
# CLAVICLE_LIFT_START degrees from hanging lifts its clavicle by CLAVICLE_LIFT_SHARE of the rest),
# and how far the chest turns from the pelvis about the trunk at most
CLAVICLE_LIFT_START = 60.0
CLAVICLE_LIFT_SHARE = 0.25
CHEST_TWIST_MAX_DEGREES = 35.0
# the motion's shoulder line counts (for the chest's turn from the pelvis) as its length's share of
# the two shoulders' distances from the chest rises through this range (a clear line: about 0.9)
SHOULDER_LINE_CLEAR = (0.5, 0.8)


def _frame(primary: np.ndarray, secondary: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(..., 3, 3) right-handed frames with columns [primary, secondary made orthogonal, their
    cross], all unit; `fallback` (3, 3) where the two vectors are degenerate or parallel."""
    x = primary / np.maximum(np.linalg.norm(primary, axis=-1, keepdims=True), 1e-12)
    y = secondary - (secondary * x).sum(-1, keepdims=True) * x
    ny = np.linalg.norm(y, axis=-1, keepdims=True)
    ok = (np.linalg.norm(primary, axis=-1) > 1e-9) & (ny[..., 0] > 1e-9 * np.maximum(
        np.linalg.norm(secondary, axis=-1), 1e-300))
    y = y / np.maximum(ny, 1e-12)
    out = np.stack([x, y, np.cross(x, y)], axis=-1)
    return np.where(ok[..., None, None], out, fallback)


def _path(parents, joint: int, anchor: int) -> list[int]:
    """Joints from just below `anchor` down to `joint` (anchor an ancestor of joint)."""
    path = [joint]
    while parents[path[-1]] != anchor:
        path.append(int(parents[path[-1]]))
    return path[::-1]


def _girdles(skeleton: Skeleton, rest: np.ndarray) -> list[tuple[int, int, tuple[int, int], bool]]:
    """(anchor, trunk joint, (left, right) limb roots, follows the model's lift) per girdle: the
    pelvis (the root; the first joint up the trunk off it in the rest; the hips; rigid) and the
    shoulder girdle (the joint both arms branch from; the first joint down the trunk off it in
    the rest; the shoulders; the clavicles lift with the model)."""
    parents = skeleton.parents
    chain = lambda j: [j] + chain(parents[j]) if j >= 0 else []  # noqa: E731  (j up to the root)
    lh, rh = skeleton.index(skeleton.left_hip), skeleton.index(skeleton.right_hip)
    ls, rs = skeleton.index(skeleton.left_shoulder), skeleton.index(skeleton.right_shoulder)
    common = set(chain(ls)) & set(chain(rs))
    chest = max(common) if common else -1
    root = skeleton.index(skeleton.root)
    if chest <= 0 or chest in (ls, rs) or root not in set(chain(lh)) & set(chain(rh)):
        return []
    trunk = chain(chest)[::-1]                      # root .. chest
    reach = max((float(np.linalg.norm(np.diff(rest[p], axis=0), axis=-1).sum()) for p in _legs(skeleton)),
                default=0.0)
    off = lambda a, b: np.linalg.norm(rest[a] - rest[b]) > 0.02 * max(reach, 1e-9)  # noqa: E731
    up = next((j for j in trunk[1:] if off(j, root)), chest)
    down = next((j for j in trunk[-2::-1] if off(j, chest)), root)
    return [(root, up, (lh, rh), False), (chest, down, (ls, rs), True)]


def _place_girdles(out: np.ndarray, joints: np.ndarray, rest: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """(J,) bool of the joints of `out` (F, J, 3) placed: each girdle's limb roots (and the joints
    between them and its anchor) put where the rig's own rest girdle puts them, turned into the
    girdle frame of the motion `joints` (F, J, 3) and hung from the anchor's place in `out`, so a
    rig keeps its own hip width, shoulder width and shoulder height whatever the motion's
    skeleton places there.

    Each frame's first axis is the trunk, up (pelvis: the trunk joint minus the root; chest: the
    chest minus the trunk joint below it) in the motion, and the anchor's offset across the limb
    line in the rest (`_rest_frame`); about it the pelvis
    turns with the motion's hip line and the chest with the pelvis, plus the motion's shoulder
    line's turn from the hip line where that line is clear (`SHOULDER_LINE_CLEAR`; a short or
    crossed line says nothing), at most CHEST_TWIST_MAX_DEGREES. A clavicle lifts (turns up about
    the chest) only with its arm: by CLAVICLE_LIFT_SHARE of the arm's angle from hanging beyond
    CLAVICLE_LIFT_START."""
    parents = np.asarray(skeleton.parents)
    placed = np.zeros(len(parents), dtype=bool)
    hip_line = None
    for anchor, trunk, (left, right), lifts in _girdles(skeleton, rest):
        sign = 1.0 if lifts else -1.0
        axis = sign * (joints[:, anchor] - joints[:, trunk])
        line = joints[:, left] - joints[:, right]
        if lifts and hip_line is not None:
            line = _turned_line(axis, hip_line, line, (np.linalg.norm(line, axis=-1) / np.maximum(
                np.linalg.norm(joints[:, left] - joints[:, anchor], axis=-1)
                + np.linalg.norm(joints[:, right] - joints[:, anchor], axis=-1), 1e-12)))
        else:
            hip_line = line
        rest_frame = _rest_frame(rest, anchor, trunk, left, right, sign)
        frames = _frame(axis, line, rest_frame)
        for limb, chain in ((left, skeleton.left_arm), (right, skeleton.right_arm)):
            lift = np.zeros(len(joints))
            names = list(chain)
            at = names.index(skeleton.joint_names[limb]) if skeleton.joint_names[limb] in names else -1
            if lifts and 0 <= at < len(names) - 1:
                elbow = skeleton.index(names[at + 1])
                arm = _unit(joints[:, elbow] - joints[:, limb], -axis)
                hanging = np.degrees(np.arccos(np.clip((arm * -_unit(axis, rest_frame[:, 0])).sum(-1), -1, 1)))
                lift = np.radians(CLAVICLE_LIFT_SHARE * np.maximum(hanging - CLAVICLE_LIFT_START, 0.0))
            turn = _lift(rest_frame.T @ (rest[limb] - rest[anchor]), lift)   # in the girdle's frame
            for j in _path(parents, limb, anchor):
                offset = rest_frame.T @ (rest[j] - rest[anchor])
                out[:, j] = out[:, anchor] + np.einsum("fij,fjk,k->fi", frames, turn, offset)
                placed[j] = True
    return placed


def _rest_frame(rest: np.ndarray, anchor: int, trunk: int, left: int, right: int, sign: float) -> np.ndarray:
    """(3, 3) a girdle's frame in the rest from its own points alone: first axis the anchor's offset
    from the limb roots' midpoint, across their line (turned to point up the trunk), second the
    limb line; so it does not depend on how the rest bends the spine (a file's first frame and
    its rig's rest pose give one girdle). The rest's trunk where the anchor sits on the line."""
    line = rest[left] - rest[right]
    up = rest[anchor] - 0.5 * (rest[left] + rest[right])
    up = up - (up @ line) / max(float(line @ line), 1e-300) * line
    trunk_axis = sign * (rest[anchor] - rest[trunk])
    if np.linalg.norm(up) < 0.05 * max(float(np.linalg.norm(line)), 1e-12):
        up = trunk_axis
    elif up @ trunk_axis < 0:
        up = -up
    return _frame(up, line, np.eye(3))


def _turned_line(axis: np.ndarray, hip_line: np.ndarray, line: np.ndarray, share: np.ndarray) -> np.ndarray:
    """(F, 3) the hip line turned about `axis` toward the shoulder `line` by the weight of a clear
    line (its `share`, `SHOULDER_LINE_CLEAR`; none where it points against the hip line), at most
    CHEST_TWIST_MAX_DEGREES."""
    from ..rotations import qaxis_angle, qrot, smoothstep

    u = _unit(axis, np.array([0.0, 1.0, 0.0]))
    flat = lambda v: v - (v * u).sum(-1, keepdims=True) * u  # noqa: E731
    h, s = flat(hip_line), flat(line)
    angle = np.arctan2((u * np.cross(h, s)).sum(-1), (h * s).sum(-1))
    weight = smoothstep(share, *SHOULDER_LINE_CLEAR) * (np.abs(angle) < np.pi / 2)
    angle = np.clip(weight * angle, -np.radians(CHEST_TWIST_MAX_DEGREES), np.radians(CHEST_TWIST_MAX_DEGREES))
    return qrot(qaxis_angle(u, angle), h)


def _lift(offset: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations in a girdle's frame that turn `offset` (3,) toward the frame's first axis
    (up) by `lift` (F,) radians (identity where the offset lies along that axis)."""
    from ..rotations import qaxis_angle, qmatrix

    k = np.cross(offset, np.array([1.0, 0.0, 0.0]))
    n = np.linalg.norm(k)
    if n < 1e-12:
        return np.broadcast_to(np.eye(3), (len(lift), 3, 3)).copy()
    return qmatrix(qaxis_angle(np.broadcast_to(k / n, (len(lift), 3)), lift))


def _keep_ankle_paths(out: np.ndarray, joints: np.ndarray, dirs: np.ndarray, lengths: np.ndarray,
                      skeleton: Skeleton) -> bool:
    """Each leg of `out` (F, J, 3) re-solved (in place, `dirs` updated) so its ankle keeps the
    floor-plane path of the motion's ankle in `joints` at the height the rig's leg gives it: the
    knee by two-bone IK in the leg's own bend plane, the foot below carried along. A planted
    foot stays planted on a rig whose thigh, shin or hip width differ from the motion's (summed
    down the leg, those would slide it as the leg sweeps). A shift of the ankle's path longer than
    ANKLE_PATH_FADE (of the leg's length) is no slide but a different pose (or a motion whose
    bones stretch): it fades out there. Returns whether any leg was re-solved."""
    from ..rotations import smoothstep
    from .solve import two_bone_ik

    parents = np.asarray(skeleton.parents)
    solved = False
    for path in _legs(skeleton):
        if len(path) != 3:
            continue
        hip, knee, ankle = path
        if lengths[knee] <= 0 or lengths[ankle] <= 0:
            continue
        shift = joints[:, ankle] - out[:, ankle]
        shift[:, 1] = 0.0
        reach = lengths[knee] + lengths[ankle]
        fade = 1.0 - smoothstep(np.linalg.norm(shift, axis=-1) / reach, *ANKLE_PATH_FADE)
        target = out[:, ankle] + fade[:, None] * shift
        below = [j for j in range(len(parents)) if skeleton.descends(j, ankle)]
        foot = out[:, below] - out[:, ankle:ankle + 1]
        out[:, knee], out[:, ankle] = two_bone_ik(out[:, hip], out[:, knee], out[:, ankle], target,
                                                  lengths[knee], lengths[ankle])
        out[:, below] = out[:, ankle:ankle + 1] + foot
        for j in (knee, ankle):
            dirs[:, j] = _unit(out[:, j] - out[:, parents[j]], dirs[:, j])
        solved = True
    return solved


def _fk(out: np.ndarray, dirs: np.ndarray, lengths: np.ndarray, parents, which) -> None:
    """Place the joints `which` (J,) bool at parent + length * direction, parents first (in place)."""
    for j in range(1, len(parents)):
        if which[j]:
            out[:, j] = out[:, parents[j]] + lengths[j] * dirs[:, j]


def _check(joints, rest, skeleton: Skeleton, constraints):
    """Arrays as float64/bool with the shapes fit_to_rig needs; ValueError saying what is wrong."""
    n_j = skeleton.num_joints
    joints = np.asarray(joints, dtype=np.float64)
    rest = np.asarray(rest, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (n_j, 3):
        raise ValueError(f"joints must have shape (frames, {n_j}, 3) for skeleton "
                         f"{skeleton.name!r}; got {joints.shape}")
    if joints.shape[0] == 0:
        raise ValueError("joints has no frames: pass at least one frame to fit")
    if rest.shape != (n_j, 3):
        raise ValueError(f"rest must have shape ({n_j}, 3) (the rig's rest joints in the skeleton's "
                         f"order); got {rest.shape}")
    for what, arr in (("joints", joints), ("rest", rest)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{what} contains NaN or inf")
    if constraints is None:
        return joints, rest, None
    try:
        mask, targets = constraints
    except (TypeError, ValueError):
        raise ValueError("constraints must be a (mask, targets) pair or None") from None
    mask, targets = np.asarray(mask), np.asarray(targets, dtype=np.float64)
    if mask.shape != joints.shape[:2]:
        raise ValueError(f"constraint mask must have shape {joints.shape[:2]} (frames, joints); "
                         f"got {mask.shape}")
    if targets.shape != joints.shape:
        raise ValueError(f"constraint targets must have shape {joints.shape}; got {targets.shape}")
    mask = mask.astype(bool)
    if not np.isfinite(targets[mask]).all():
        raise ValueError("constraint targets contain NaN or inf where the mask is set")
    return joints, rest, (mask, targets)


def fit_to_rig(joints: np.ndarray, rest: np.ndarray, skeleton: Skeleton,
               constraints: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(F, J, 3) generated joints -> the rig's segment lengths, meeting (mask, targets).

    rest: (J, 3) the rig's rest joints (its segment lengths, hip and shoulder girdles).
    constraints: (mask (F, J) bool, targets (F, J, 3)) in the same space, or None. Directions
    come from the generated joints, except that the hips and shoulders sit where the rig's own
    rest girdles put them (turned with the generated pelvis and chest, the clavicles lifted only
    with the arms: `_place_girdles`) and each knee bends so its ankle keeps the generated
    floor-plane path (`_keep_ankle_paths`: planted feet stay planted); the root keeps its
    horizontal path (Y is up) and each frame is lifted or lowered so its lowest foot joint keeps
    its generated height (feet stay on the cleaned-up floor with any leg length). Constrained
    joints sit on their targets; the
    joints between them and their nearest constrained ancestor (or the root) are solved by
    multi-end FABRIK; when a target is out of reach of the chain from the root, the root
    moves toward it. Other joints follow their parents rigidly.
    """
    joints, rest, constraints = _check(joints, rest, skeleton, constraints)
    parents = np.asarray(skeleton.parents)
    J = joints.shape[1]
    lengths = np.concatenate([[0.0], np.linalg.norm(rest[1:] - rest[parents[1:]], axis=-1)])
    rest_dirs = _unit(rest - rest[np.maximum(parents, 0)], np.array([0.0, 1.0, 0.0]))
    dirs = _unit(joints - joints[:, np.maximum(parents, 0)], rest_dirs[None])
    out = joints.copy()
    _fk(out, dirs, lengths, parents, np.ones(J, dtype=bool))
    placed = _place_girdles(out, joints, rest, skeleton)
    if placed.any():  # the rig's girdles: their joints' segments take the placed directions
        below = np.zeros(J, dtype=bool)
        for j in range(1, J):
            below[j] = (placed[parents[j]] or below[parents[j]]) and not placed[j]
        seg = out - out[:, np.maximum(parents, 0)]
        dirs[:, placed] = _unit(seg[:, placed], dirs[:, placed])
        _fk(out, dirs, lengths, parents, below)
    feet = [skeleton.index(f) for f in skeleton.feet]
    if feet:  # the rig's legs differ: lift or lower each frame so the lowest foot keeps its height
        out[..., 1] += (joints[:, feet, 1].min(axis=1) - out[:, feet, 1].min(axis=1))[:, None]
    if feet and _keep_ankle_paths(out, joints, dirs, lengths, skeleton):  # the lowest foot's height again
        out[..., 1] += (joints[:, feet, 1].min(axis=1) - out[:, feet, 1].min(axis=1))[:, None]
    if constraints is None:
        return out
    mask, targets = constraints
    rows, inverse = np.unique(mask, axis=0, return_inverse=True)
    for g, row in enumerate(rows):
        if row.any():
            frames = inverse.reshape(-1) == g
            out[frames] = _solve_constrained(out[frames], dirs[frames], targets[frames], row,
                                             lengths, parents)
    return out


def _solve_constrained(pos, dirs, targets, fixed, lengths, parents, iters: int = 200,
                       tol: float = 1e-5) -> np.ndarray:
    """Multi-end FABRIK for frames sharing one constraint pattern `fixed` (J,) bool."""
    J = len(parents)
    chain = np.zeros(J, dtype=bool)  # joints between a constrained joint and its anchor
    for c in np.flatnonzero(fixed):
        p = parents[c]
        while p >= 0 and not fixed[p]:
            chain[p] = True
            p = parents[p]
    pos = pos.copy()
    pos[:, fixed] = targets[:, fixed]
    kids = [[c for c in range(J) if parents[c] == p and (chain[c] or fixed[c])] for p in range(J)]
    ends = [c for c in np.flatnonzero(fixed) if c > 0 and chain[parents[c]]]
    base = pos[:, 0].copy()
    for it in range(iters):
        for p in range(J - 1, -1, -1):  # backward: pull each chain joint toward its children
            if chain[p]:
                pos[:, p] = np.mean([pos[:, c] + lengths[c] * _unit(pos[:, p] - pos[:, c], 0.0)
                                     for c in kids[p]], axis=0)
        if chain[0]:
            pos[:, 0] = base
        for j in range(1, J):           # forward: restore lengths from the anchors out
            if chain[j]:
                pos[:, j] = pos[:, parents[j]] + lengths[j] * _unit(pos[:, j] - pos[:, parents[j]], 0.0)
        if not ends:
            break
        gaps = np.stack([targets[:, c] - pos[:, parents[c]] for c in ends], axis=1)
        dist = np.linalg.norm(gaps, axis=-1)
        excess = dist - lengths[ends][None]
        if np.abs(excess).max() < tol:
            break
        if chain[0] and it >= 10:       # still out of reach: walk the root toward the targets
            pull = np.maximum(excess, 0.0)[..., None] * gaps / np.maximum(dist, 1e-12)[..., None]
            base = base + pull.mean(axis=1)
    _fk(pos, dirs, lengths, parents, ~fixed & ~chain)
    return pos


def refit_constrained(baked: np.ndarray, rest: np.ndarray, skeleton: Skeleton,
                      constraints: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Joints for a second bake, from the (F, J, 3) joints a rig really showed after one.

    The fit treats every segment as free to point anywhere, but on many rigs a branch (hips
    or clavicles sitting on a spine bone) moves rigidly with its parent bone. After a bake
    the rig's own pose is known, so keep it and change only what every rig reproduces: the
    joint above each constrained joint (the elbow for a wrist) and the constrained joints'
    descendants are solved again, and when a target is out of that limb's reach the whole
    body moves toward it (a root translation).
    """
    mask, targets = (np.asarray(a) for a in constraints)
    mask = mask.astype(bool)
    baked, rest = np.asarray(baked, dtype=np.float64), np.asarray(rest, dtype=np.float64)
    parents = np.asarray(skeleton.parents)
    pinned = mask.any(axis=0)
    free = np.zeros_like(pinned)
    for j in range(1, len(parents)):
        free[j] = pinned[parents[j]] or free[parents[j]]
    limbs = []  # (constrained joint, its solved parent, the anchor above)
    for c in np.flatnonzero(pinned):
        p = parents[c]
        if p > 0 and not pinned[p] and parents[p] >= 0:
            free[p] = True
            limbs.append((c, p, parents[p]))
    shift, count = np.zeros((baked.shape[0], 3)), np.zeros((baked.shape[0], 1))
    for c, p, a in limbs:
        reach = np.linalg.norm(rest[c] - rest[p]) + np.linalg.norm(rest[p] - rest[a])
        gap = targets[:, c] - baked[:, a]
        dist = np.linalg.norm(gap, axis=-1, keepdims=True)
        deficit = np.maximum(dist - 0.98 * reach, 0.0) * mask[:, c:c + 1]
        shift += deficit * gap / np.maximum(dist, 1e-12)
        count += mask[:, c:c + 1]
    moved = baked + (shift / np.maximum(count, 1.0))[:, None, :]
    fixed = mask | ~free[None, :]
    goal = np.where(mask[..., None], targets, moved)
    return fit_to_rig(moved, rest, skeleton, (fixed, goal))
