"""Per-frame joint tracks (numpy): low-pass, rate limits and paces shared by the sampler and the rig."""
from __future__ import annotations

import numpy as np

UP = 1                 # world tracks are Y-up metres
FLOOR_PLANE = [0, 2]   # ... so the floor plane is x and z


def smooth_tracks(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian low-pass along frames of (N, J, 3) tracks (ends padded by repeating them)."""
    if sigma <= 0 or x.shape[0] < 3:
        return x.copy()
    radius = int(np.ceil(3 * sigma))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], radius, 0)])
    out = np.zeros_like(x)
    for i, w in enumerate(taps):
        out += w * padded[i:i + x.shape[0]]
    return out


def lowpass_tracks(x: np.ndarray, cutoff_hz: float, fps: float) -> np.ndarray:
    """Zero-phase low-pass along frames of (N, ...) tracks: a second-order Butterworth run forward
    and backward (flat to about half of `cutoff_hz`, half the power at it, falling as the fourth
    power of the frequency above), the ends padded by point reflection so a moving track keeps its
    slope there; a cutoff at or above the Nyquist frequency (or <= 0) leaves the tracks as they are."""
    x = np.asarray(x, np.float64)
    n = x.shape[0]
    if n < 3 or not 0 < cutoff_hz < 0.5 * fps:
        return x.copy()
    k = np.tan(np.pi * cutoff_hz / fps)
    norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
    b0, a1, a2 = k * k * norm, 2.0 * (k * k - 1.0) * norm, (1.0 - np.sqrt(2.0) * k + k * k) * norm
    b1, b2 = 2.0 * b0, b0

    def forward(v: np.ndarray) -> np.ndarray:   # transposed direct form II, started at rest on v[0]
        z1, z2 = (b1 - a1 + b2 - a2) * v[0], (b2 - a2) * v[0]
        out = np.empty_like(v)
        for t in range(len(v)):
            y = b0 * v[t] + z1
            z1, z2 = b1 * v[t] - a1 * y + z2, b2 * v[t] - a2 * y
            out[t] = y
        return out

    pad = min(n - 1, 3 * int(np.ceil(fps / cutoff_hz)))
    padded = np.concatenate([2 * x[:1] - x[pad:0:-1], x, 2 * x[-1:] - x[-2:-pad - 2:-1]])
    return forward(forward(padded)[::-1])[::-1][pad:pad + n]


def _near_steps(size: np.ndarray, span: int) -> np.ndarray:
    """(2 * span, N - 1, J): each frame's one-frame step sizes (N - 1, J) within `span` frames either
    side, the step itself left out (the ends repeated)."""
    n = size.shape[0]
    padded = np.pad(size, ((span, span), (0, 0)), mode="edge")
    return np.stack([padded[span + k:span + k + n] for k in range(-span, span + 1) if k], 0)


def steps_at_most(x: np.ndarray, bound: np.ndarray, sigma: float) -> np.ndarray:
    """(N, J, 3) tracks whose one-frame steps keep to bound (N - 1, J) (m/frame): the part of each
    step beyond it is Gaussian low-passed (`sigma` frames, zero past the ends) along the track's
    steps and the path rebuilt from them, so an over-long step becomes a ramp over its neighbours
    (a step into a run of long ones may stay above the bound) and the track is unchanged away from
    it (an excess within 3 sigma of an end moves the rest of the track by the part spread past it)."""
    x = np.asarray(x, np.float64)
    steps = np.diff(x, axis=0)
    size = np.linalg.norm(steps, axis=-1)
    excess = steps * np.clip(1.0 - bound / np.maximum(size, 1e-12), 0.0, None)[..., None]
    if sigma <= 0 or not excess.any():
        return x.copy()
    radius = int(np.ceil(3 * sigma))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    zeros = np.zeros((radius,) + excess.shape[1:])
    padded = np.concatenate([zeros, excess, zeros])
    spread = sum(w * padded[i:i + len(excess)] for i, w in enumerate(taps / taps.sum()))
    return x + np.concatenate([np.zeros_like(x[:1]), np.cumsum(spread - excess, axis=0)])


def spikes_spread(x: np.ndarray, ratio: float, sigma: float, span: int = 2) -> np.ndarray:
    """(N, J, 3) tracks whose one-frame steps stand out spread over their neighbouring frames
    (`steps_at_most`): a step longer than `ratio` x the larger of the median of the joint's steps
    within `span` frames either side (itself left out) and the median of all its steps keeps that
    much, so a one-frame jump (a seam between windows) becomes a ramp and a one-frame spike a blip;
    ratio <= 0, sigma <= 0 or under 2 * span + 2 frames: unchanged."""
    x = np.asarray(x, np.float64)
    if ratio <= 0 or sigma <= 0 or x.shape[0] < 2 * span + 2:
        return x.copy()
    size = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    bound = ratio * np.maximum(np.median(_near_steps(size, span), axis=0), np.median(size, axis=0))
    return steps_at_most(x, bound, sigma)


def jitter_smoothed(x: np.ndarray, sigma: float, keep_hz: float, fps: float) -> np.ndarray:
    """(N, J, 3) tracks with what moves faster than about `keep_hz` Gaussian low-passed (`sigma`
    frames) and the slower motion kept as it is (`lowpass_tracks`): a sampler's frame-to-frame
    jitter goes, a stride's or a strike's acceleration stays, and no step gets longer than x's
    longest within 2 frames of it (`steps_at_most`); keep_hz <= 0: all of it low-passed (Gaussian)."""
    if sigma <= 0 or x.shape[0] < 3:
        return np.array(x, np.float64, copy=True)
    if keep_hz <= 0:
        return smooth_tracks(x, sigma)
    slow = lowpass_tracks(x, keep_hz, fps)
    out = slow + smooth_tracks(x - slow, sigma)
    if x.shape[0] < 6:
        return out
    # the low-pass rings where a joint speeds up within a frame or two (a kick's foot 198 ->
    # 204 mm/frame): no step longer than the longest of x's within 2 frames of it
    size = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    return steps_at_most(out, np.maximum(size, _near_steps(size, 2).max(axis=0)), sigma)


def rate_limited_above(values: np.ndarray, max_step: float | np.ndarray) -> np.ndarray:
    """The lowest (N,) track that is >= `values` everywhere and changes by at most `max_step` per
    frame (a number, or (N,): the change allowed onto each frame; entry 0 unused): each peak
    widened into a ramp (max over s of values[s] - the allowed change between s and t)."""
    v = np.asarray(values, np.float64)
    steps = np.broadcast_to(np.asarray(max_step, np.float64), v.shape)
    if len(v) < 2 or not np.isfinite(steps[1:]).all():
        return v.copy()
    # the change allowed from frame 0 on (a number: exactly t * max_step, the peaks kept to the bit)
    t = np.arange(len(v)) * float(max_step) if np.ndim(max_step) == 0 else np.concatenate([[0.0], np.cumsum(steps[1:])])
    rising = np.maximum.accumulate(v + t) - t                      # ramps down after each peak
    falling = (np.maximum.accumulate((v - t)[::-1]) + t[::-1])[::-1]   # ramps up before it
    return np.maximum(rising, falling)


# a root's pace is measured over this long each side of a frame (0.1 s: 3 frames at 30 fps);
# one-frame steps let a root's jitter pass for speed
PACE_SECONDS = 0.1
# the actor's pace that licenses the reactor's is its fastest within this long each side
ACTOR_PACE_SECONDS = 0.5
# between two keyed root positions the reactor may move this times the mean pace between them
# (an eased move from one to the other peaks at 1.5x its mean)
KEY_PACE_MARGIN = 2.0


def pace(path: np.ndarray, span: int) -> np.ndarray:
    """(K, L, D) paths -> (K, L - 1) speed onto frames 1..L-1: the displacement from frame
    t - 1 - span to t + span (clipped to the path) per frame; span 0 = the one-frame step."""
    length = path.shape[1]
    onto = np.arange(1, length)
    start, end = np.maximum(onto - 1 - span, 0), np.minimum(onto + span, length - 1)
    return np.linalg.norm(path[:, end] - path[:, start], axis=-1) / (end - start)


def follow_at_most(path: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """A path (N, D) followed from its first point with steps no longer than limit[t] onto frame
    t (limit (N,), limit[0] unused): equal to the path until it outruns the limit, then heading
    straight for it at the limit until it has caught up."""
    out = np.array(path, np.float64, copy=True)
    steps = np.linalg.norm(np.diff(out, axis=0), axis=-1)
    t = 1
    while t < len(out):
        ahead = np.nonzero(steps[t - 1:] > limit[t:] + 1e-12)[0]
        if not len(ahead):
            break
        t += int(ahead[0])                       # out[t - 1] is on the path; frame t outruns it
        while t < len(out):
            gap = out[t] - out[t - 1]            # out[t] still holds path[t]
            length = float(np.linalg.norm(gap))
            t += 1
            if length <= limit[t - 1]:
                break                            # caught up: on the path again
            out[t - 1] = out[t - 2] + gap * (limit[t - 1] / length)
    return out


def root_at_most(x: np.ndarray, root: int, cap: np.ndarray) -> np.ndarray:
    """Motions x (K, N, J, 3) shifted on the floor plane, all joints alike, so that the root
    moves at most cap[t] onto frame t (`follow_at_most`: on its own path wherever it is slower),
    its rise and fall included: the floor-plane step gets what the vertical one leaves of the
    cap, at least half of it (a reactor walking in at the cap bobs, and the bob alone would take
    its root's steps past the cap)."""
    out = np.array(x, np.float64, copy=True)
    cap = np.asarray(cap, np.float64)
    for k in range(len(out)):
        path = out[k, :, root][:, FLOOR_PLANE]
        rise = np.abs(np.diff(out[k, :, root, UP], prepend=out[k, :1, root, UP]))
        flat = np.where(np.isfinite(cap), np.sqrt(np.maximum(cap ** 2 - rise ** 2, 0.25 * cap ** 2)), cap)
        out[k][..., FLOOR_PLANE] += (follow_at_most(path, flat) - path)[:, None]
    return out


def largest_step(motion: np.ndarray, joints: np.ndarray | list[int] | None = None) -> float:
    """The largest one-frame step (m/frame at the motion's fps) of the given joints (default: all)."""
    p = np.asarray(motion, np.float64)
    if joints is not None:
        p = p[:, np.asarray(joints, np.int64)]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=-1).max(initial=0.0))


def limb_at_most(x: np.ndarray, anchor: int, joints: list[int], cap: np.ndarray,
                 carried: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """(N, J, 3) tracks x whose `joints` (an elbow, a wrist) move at most about cap[t] m onto frame t
    (cap (N,), entry 0 unused): each follows its path relative to `anchor` (the shoulder) with steps
    no longer than what the anchor's own step leaves of the cap, at least half of it (`follow_at_most`:
    on its path wherever it is slower, lagging and catching up where it is faster); the joints of
    `carried` (joint -> indices) move with theirs (a hand with its wrist)."""
    out = np.array(x, np.float64, copy=True)
    cap = np.asarray(cap, np.float64)
    base = out[:, anchor]
    own = np.concatenate([[0.0], np.linalg.norm(np.diff(base, axis=0), axis=-1)])
    limit = np.where(np.isfinite(cap), np.maximum(cap - own, 0.5 * cap), cap)
    for j in joints:
        rel = out[:, j] - base
        moved = follow_at_most(rel, limit) - rel
        out[:, j] += moved
        for c in (carried or {}).get(j, ()):
            out[:, c] += moved
    return out


def actor_pace_cap(actor_root: np.ndarray, factor: float, fps: float, floor_step: float,
                   keyed: np.ndarray | None = None, keys: np.ndarray | None = None) -> np.ndarray:
    """(N,) m/frame a reactor's root may move onto each frame: `factor` x the fastest pace of
    the actor's root (N, 2 floor-plane points) within ACTOR_PACE_SECONDS, at least `floor_step`
    m/frame; between two keyed root positions (keyed (N,) bool, keys (N, 2)) also KEY_PACE_MARGIN
    x the pace that gets from one to the next in time. Frame 0's entry is unused."""
    span, reach = max(1, round(PACE_SECONDS * fps)), round(ACTOR_PACE_SECONDS * fps)
    own = np.concatenate([[0.0], pace(np.asarray(actor_root, np.float64)[None], span)[0]])
    fastest = np.array([own[max(0, t - reach):t + reach + 1].max() for t in range(len(own))])
    cap = np.maximum(factor * fastest, floor_step)
    if keyed is not None and keyed.any():
        frames = np.flatnonzero(keyed)
        for a, b in zip(frames[:-1], frames[1:]):
            need = np.linalg.norm(keys[b] - keys[a]) / (b - a)
            cap[a + 1:b + 1] = np.maximum(cap[a + 1:b + 1], KEY_PACE_MARGIN * need)
    return cap


def dilated(frames: np.ndarray, radius: int) -> np.ndarray:
    """(N,) bool: True within `radius` frames of any True in `frames` (any N, any radius)."""
    on = np.flatnonzero(frames)
    out = np.zeros(len(frames), dtype=bool)
    if len(on) and radius >= 0:
        counts = np.zeros(len(frames) + 1, dtype=int)
        np.add.at(counts, np.maximum(on - radius, 0), 1)
        np.add.at(counts, np.minimum(on + radius + 1, len(frames)), -1)
        out = np.cumsum(counts[:-1]) > 0
    return out
