"""The two small solvers that the cleanup, the sampler and the pin reach share (numpy): analytic
two-bone IK, and constraints met exactly with their residual eased into the frames around them."""
from __future__ import annotations

import numpy as np

from .tracks import smooth_tracks

# m: how much of a default bend direction joins a chain's own, so a nearly straight one keeps a side
BEND_DEFAULT_WEIGHT = 0.05


def two_bone_ik(root: np.ndarray, mid: np.ndarray, end: np.ndarray, target: np.ndarray,
                upper: np.ndarray | float | None = None, lower: np.ndarray | float | None = None,
                pole: np.ndarray | None = None, soft: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """New (mid, end) (..., 3) so that end reaches `target` from a fixed root, bones kept.

    The bend stays in the plane of root, target and the current mid joint (knee/elbow
    direction kept), or bends toward `pole` (..., 3), a direction, where given. Bone lengths
    default to the current ones; an unreachable target is approached along the straight limb.
    soft (metres, "soft IK"): within this of full reach the limb straightens asymptotically
    and the end stops short of the target, so the knee does not snap straight in a frame.
    """
    upper = np.linalg.norm(mid - root, axis=-1) if upper is None else np.asarray(upper, np.float64)
    lower = np.linalg.norm(end - mid, axis=-1) if lower is None else np.asarray(lower, np.float64)
    d = target - root
    dist = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(dist, 1e-9)[..., None]
    dist = soft_limit(dist, upper + lower, soft)
    reach = np.clip(dist, np.abs(upper - lower) + 1e-6, upper + lower - 1e-6)
    bend = mid - root if pole is None else pole
    pole = bend - (bend * u).sum(-1, keepdims=True) * u
    norm = np.linalg.norm(pole, axis=-1, keepdims=True)
    fallback = np.cross(u, np.array([1.0, 0.0, 0.0]))  # only for a perfectly straight limb
    pole = np.where(norm > 1e-6, pole / np.maximum(norm, 1e-9), fallback / np.maximum(
        np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-9))
    cos_a = np.clip((upper ** 2 + reach ** 2 - lower ** 2) / (2 * upper * reach), -1.0, 1.0)
    new_mid = root + upper[..., None] * (cos_a[..., None] * u + np.sqrt(1 - cos_a ** 2)[..., None] * pole)
    new_end = root + reach[..., None] * u
    return new_mid, new_end


def steady_bend(root: np.ndarray, target: np.ndarray, bend: np.ndarray, sigma: float,
                default: np.ndarray) -> np.ndarray:
    """(N, 3) unit bend directions for a two-bone chain over N frames (a `two_bone_ik` pole): `bend`
    (N, 3) made perpendicular to root -> target (N, 3 each), with BEND_DEFAULT_WEIGHT m of `default`
    (3,) (an elbow's: down) added so a bend that passes close to the line keeps a side, then
    low-passed as unit vectors over `sigma` frames and made perpendicular again: where the chain's
    own bend crosses the line the bend plane turns over a few frames instead of flipping in one
    (a reaching elbow swung 188 mm in a frame)."""
    u = target - root
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)

    def across(v: np.ndarray) -> np.ndarray:
        v = v - (v * u).sum(-1, keepdims=True) * u
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)

    own = bend - (bend * u).sum(-1, keepdims=True) * u
    side = across(own + BEND_DEFAULT_WEIGHT * across(np.broadcast_to(np.asarray(default, np.float64), own.shape)))
    if sigma > 0 and len(side) > 1:
        side = across(smooth_tracks(side[:, None], sigma)[:, 0])
    return side


def soft_limit(dist: np.ndarray, limit: np.ndarray | float, soft: float) -> np.ndarray:
    """Distances eased onto `limit` ("soft IK"): unchanged below limit - soft, then approaching
    limit asymptotically, so a limb running out of reach slows to a stop over about `soft`
    metres instead of in one frame; soft <= 0: unchanged."""
    if soft <= 0:
        return dist
    start = limit - soft
    return np.where(dist > start, start + soft * (1 - np.exp(-(dist - start) / soft)), dist)


def chain_lengths(x: np.ndarray, root: int, mid: int, end: int) -> tuple[float, float]:
    """The median lengths over the clip (N, J, 3) of a two-bone chain's bones (thigh and shin,
    upper arm and forearm): what the IK keeps and what a limb's reach is measured by."""
    return (float(np.median(np.linalg.norm(x[:, mid] - x[:, root], axis=-1))),
            float(np.median(np.linalg.norm(x[:, end] - x[:, mid], axis=-1))))


def bone_lengths(x: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """(B,) median length of each (child, parent) bone of x (..., N, J, 3) over its frames."""
    d = x[..., bones[:, 0], :] - x[..., bones[:, 1], :]
    return np.median(np.linalg.norm(d, axis=-1).reshape(-1, len(bones)), axis=0)


def with_bone_lengths(x: np.ndarray, bones: np.ndarray, lengths: np.ndarray,
                      legs: list[tuple[int, int, int, list[int]]] = ()) -> np.ndarray:
    """x (..., N, J, 3) with each (child, parent) bone (parents first) at `lengths` (B,), its
    direction kept: each child is re-placed from its already re-placed parent. legs (hip,
    knee, ankle, joints below the ankle): each ankle stays where x has it (within the leg's
    reach) and the knee is solved by two-bone IK, the foot below carried with the ankle, so a
    planted foot stays planted (re-placed from the knee, the feet would slide with it)."""
    out = np.array(x, dtype=np.float64, copy=True)
    for (c, p), length in zip(bones, lengths):
        d = x[..., c, :] - x[..., p, :]
        out[..., c, :] = out[..., p, :] + d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9) * length
    index = {(int(c), int(p)): i for i, (c, p) in enumerate(bones)}
    for hip, knee, ankle, below in legs:
        upper, lower = lengths[index[(knee, hip)]], lengths[index[(ankle, knee)]]
        foot = out[..., below, :] - out[..., ankle:ankle + 1, :]
        out[..., knee, :], out[..., ankle, :] = two_bone_ik(out[..., hip, :], out[..., knee, :], out[..., ankle, :],
                                                            x[..., ankle, :], upper, lower)
        out[..., below, :] = out[..., ankle:ankle + 1, :] + foot
    return out


def ease_to_targets(x, mask: np.ndarray, targets, falloff: int, max_step: float = 0.0, longest: int = 0):
    """Pins/keys met exactly, their residual eased into the `falloff` frames around them.

    x (..., N, J, 3) numpy or torch, mask (N, J) bool, targets (N, J, 3) broadcast over the
    leading axes. The residual (target - x) of each constrained joint spreads to the same
    joint on nearby unconstrained frames with a raised-cosine weight of the distance to the
    nearest constrained frame (1 at the key, 0 at `falloff` frames away); the residuals of the
    keys within reach are averaged with the same weights, and scaled by the nearest key's weight:
    normalized by the summed weights alone, a long run of keys' residual stays at full strength
    for half the falloff and drops within the last few frames (a jump of up to 165 mm/frame²
    after 16 keyed frames). max_step (m/frame, 0: off): a joint whose largest residual the
    raised cosine would carry faster than this eases over as many frames as keep it to that
    speed, at most `longest` (a key that raises an arm 60 degrees is reached over a second, not
    a quarter of one).
    """
    m = mask[..., None] * 1.0
    if hasattr(x, "new_tensor"):
        m, targets = x.new_tensor(m), x.new_tensor(targets)
    resid = (targets - x) * m
    out = x + resid
    if falloff > 0:
        n, joints = mask.shape
        spans = np.full(joints, float(falloff))
        if max_step > 0 and mask.any():
            r = resid.detach().cpu().numpy() if hasattr(resid, "detach") else np.asarray(resid)
            size = np.linalg.norm(r, axis=-1).reshape((-1,) + mask.shape).max(0)   # (N, J) over leading axes
            need = np.ceil(0.5 * np.pi * size.max(0) / max_step) - 1.0      # the cosine's peak slope
            spans = np.clip(need, falloff, max(longest, falloff))
        reach = int(spans.max())
        num, den, near = resid * 0.0, m * 0.0, m * 0.0
        for d in range(-reach, reach + 1):
            if d == 0 or abs(d) >= n:
                continue
            w = np.where(abs(d) <= spans, 0.5 * (1.0 + np.cos(np.pi * abs(d) / (spans + 1))), 0.0)   # (J,)
            w = w[:, None] if not hasattr(x, "new_tensor") else x.new_tensor(w[:, None])
            src, dst = (slice(0, n - d), slice(d, n)) if d > 0 else (slice(-d, n), slice(0, n + d))
            num[..., dst, :, :] += w * resid[..., src, :, :]
            den[..., dst, :, :] += w * m[src]
            near[dst] += (w * m[src] - near[dst]).clip(min=0.0)          # the nearest key's weight
        spread = num / den.clip(min=1e-12) * near
        out = out + spread * (1.0 - m)
    return out


def segment_closest_points(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray,
                           q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(on the first, on the second), each (..., 3): the closest points of segments p1-q1 and p2-q2
    (all (..., 3), per row): the lines' closest points clamped onto the segments (Ericson,
    Real-Time Collision Detection 5.1.9)."""
    p1, q1, p2, q2 = (np.asarray(v, np.float64) for v in (p1, q1, p2, q2))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.maximum((d1 * d1).sum(-1), 1e-12)
    e = np.maximum((d2 * d2).sum(-1), 1e-12)
    b, c, f = (d1 * d2).sum(-1), (d1 * r).sum(-1), (d2 * r).sum(-1)
    denom = a * e - b * b
    s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    return p1 + d1 * s[..., None], p2 + d2 * t[..., None]

