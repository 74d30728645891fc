"""Fitting generated joints to a rig's proportions (pure numpy).

Baking turns joint positions into bone rotations, so the rig's own segment lengths decide
where its joints land. Giving the baker joints that already have the rig's lengths (and hit
the pins and keys) makes what is baked what was asked for: pinned joints and keyed poses
come out exactly instead of being off by the model-vs-rig proportion difference.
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

    rest: (J, 3) the rig's rest joints (its segment lengths). constraints: (mask (F, J) bool,
    targets (F, J, 3)) in the same space, or None. Directions come from the generated joints;
    the root keeps its horizontal path (Y is up) and each frame is lifted or lowered so its
    lowest foot joint keeps its generated height (feet stay on the cleaned-up floor with any
    leg length). Constrained joints sit on their targets; the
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
    feet = [skeleton.index(f) for f in skeleton.feet]
    if feet:  # the rig's legs differ: lift or lower each frame so the lowest foot keeps its height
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
