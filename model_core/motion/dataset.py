"""Two-person pair datasets: load takes, split them honestly, cut windows, augment, normalize.

Formats (`data.format`):
- `cmu_pairs`: `<root>/<take>/` with exactly two BVH files (sorted: first = person a).
- `remocap`:   `<root>/<split>/<take>/0/motion.bvh` and `.../1/motion.bvh` (any depth).
- `npz`:       `<root>/*.npz` (or one file) with `actor`, `reactor` (F, J, 3) metres,
               `fps` and `skeleton` (the JSON of `Skeleton.describe()`); see `save_pair_npz`.
- `somof`:     the 3DPW SoMoF JSON (each window is a take).

Honest splits. Each take is split into segments in its own time before any resampling, and
windows are cut inside one segment only, so no train window (time warp included) touches a
held-out frame:
- `holdout = "time"`: [holdout_start, holdout_start + holdout_fraction) of every take is held
  out. Windows that would straddle a boundary are never formed (the gap): frames next to
  a boundary are only used by windows on their own side.
- `holdout = "windows"`: each take is tiled into non-overlapping blocks of one window; a
  seeded `holdout_fraction` of all blocks is held out; training windows are cut (with
  `stride`) inside the runs of blocks that stay.
Validation windows use phase 0 only and no augmentation. Training windows also use the other
phases of an integer decimation (120 -> 30 fps: start frames 0..3), which are different
samples of the same motion.

Single-person trials (`data.solo_root`, see `motion/single.py`) become reactor-only windows
(`solo_datasets`): the actor is absent (`actor_present` 0, zero actor arrays), the window
frame is the person's own, turned by a uniform random yaw and moved by a random ground
offset (training only), so the prior covers every place and facing a reactor may have.
`data.solo_holdout` names whole trials kept for validation.

Augmentation (training only, per draw): mirror (left/right joint swap + X reflection, in
world space), time warp (speed in 1 +- time_warp, via `sample_at`), time reversal of pair
windows (both people played backwards, with probability time_reverse), and a yaw jitter. World
yaw rotation would be undone by the per-window canonical facing, so the jitter is added to
the canonical yaw itself (up to +- yaw_degrees): the network sees pairs turned slightly
away from the exact canonical facing, as it will when the facing estimate is noisy.
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import ConfigError, DataConfig
from ..normalization import ORIGINS, Stats, WindowFrame, to_model, window_frame
from ..skeleton import Skeleton
from .bvh import joint_positions_for, read_bvh
from .resample import sample_at
from .single import SingleDataError, load_solo_takes, trial_key
from .somof import SOMOF_FPS, somof_windows

FORMATS = ("cmu_pairs", "remocap", "npz", "somof")
_STATS_ITEMS = 4096


class DataError(ValueError):
    """Training data is missing or malformed; the message says what to fix."""


@dataclass(frozen=True)
class Take:
    """One recorded pair: both people's world positions (F, J, 3), metres, Y-up, at `fps`."""

    name: str
    a: np.ndarray
    b: np.ndarray
    fps: float


@dataclass(frozen=True)
class Segment:
    """A contiguous piece of one take that belongs to one split (source frames [lo, hi))."""

    take: str
    lo: int
    a: np.ndarray
    b: np.ndarray
    fps: float


# ---- loading -------------------------------------------------------------------------------
def _resolve(root: str) -> Path:
    path = Path(root).expanduser()
    if not path.exists():
        raise DataError(f"data.root {root!r} does not exist (resolved to {path.resolve()}); "
                        "point data.root at your data folder")
    return path


def _bvh_person(path: Path, skeleton: Skeleton, scale: float) -> tuple[np.ndarray, float]:
    motion = read_bvh(path)
    return joint_positions_for(skeleton, motion, scale), motion.fps


def _snap_fps(fps: float) -> float:
    """BVH frame times are rounded (.0083333): snap 120.0005 back to 120."""
    return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps


def _pair_from_bvh(name: str, files: list[Path], skeleton: Skeleton, scale: float) -> Take:
    (pa, fa), (pb, fb) = (_bvh_person(f, skeleton, scale) for f in files)
    fa, fb = _snap_fps(fa), _snap_fps(fb)
    if abs(fa - fb) > 1e-3 * fa:
        raise DataError(f"take {name}: the two BVH files have different frame rates "
                        f"({fa:.3f} and {fb:.3f} fps)")
    frames = min(len(pa), len(pb))
    return Take(name, pa[:frames], pb[:frames], fa)


def load_cmu_pairs(root: str, skeleton: Skeleton, scale: float) -> list[Take]:
    """Takes from `<root>/<take>/{a,b}.bvh` (root may also be one take folder)."""
    base = _resolve(root)
    folders = [base] if any(base.glob("*.bvh")) else sorted(d for d in base.iterdir() if d.is_dir())
    takes = []
    for folder in folders:
        files = sorted(folder.glob("*.bvh"))
        if not files:
            continue
        if len(files) != 2:
            raise DataError(f"take {folder} has {len(files)} BVH file(s) {[f.name for f in files]}; "
                            "a pair take needs exactly two (a.bvh = actor, b.bvh = reactor)")
        takes.append(_pair_from_bvh(folder.name, files, skeleton, scale))
    if not takes:
        raise DataError(f"no takes under {base}: expected <take>/a.bvh and <take>/b.bvh")
    return takes


def load_remocap(root: str, skeleton: Skeleton, scale: float) -> list[Take]:
    """Takes from ReMoCap's `<split>/<take>/0/motion.bvh` and `<split>/<take>/1/motion.bvh`."""
    base = _resolve(root)
    groups: dict[Path, list[Path]] = {}
    for f in sorted(base.rglob("motion.bvh")):
        groups.setdefault(f.parent.parent, []).append(f)
    takes = []
    for take_dir, files in sorted(groups.items()):
        people = sorted(f.parent.name for f in files)
        if people != ["0", "1"]:
            raise DataError(f"take {take_dir} has person folders {people}; ReMoCap takes need "
                            "exactly 0/motion.bvh and 1/motion.bvh")
        name = str(take_dir.relative_to(base)) if take_dir != base else take_dir.name
        takes.append(_pair_from_bvh(name, [take_dir / "0" / "motion.bvh",
                                           take_dir / "1" / "motion.bvh"], skeleton, scale))
    if not takes:
        raise DataError(f"no ReMoCap takes under {base}: expected <split>/<take>/0/motion.bvh "
                        "and <split>/<take>/1/motion.bvh")
    return takes


def save_pair_npz(path: str | Path, actor: np.ndarray, reactor: np.ndarray, fps: float,
                  skeleton: Skeleton) -> None:
    """Write a pair as `.npz` (actor, reactor (F, J, 3) metres Y-up, fps, skeleton JSON)."""
    actor, reactor = np.asarray(actor, np.float32), np.asarray(reactor, np.float32)
    for who, arr in (("actor", actor), ("reactor", reactor)):
        if arr.ndim != 3 or arr.shape[1:] != (skeleton.num_joints, 3):
            raise DataError(f"{who} must have shape (frames, {skeleton.num_joints}, 3), got {arr.shape}")
    np.savez(path, actor=actor, reactor=reactor, fps=np.float64(fps),
             skeleton=np.array(json.dumps(skeleton.describe())))


def load_pair_npz(path: str | Path, skeleton: Skeleton) -> Take:
    """Read a pair `.npz`, mapping its joints onto `skeleton` by name."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("actor", "reactor", "fps", "skeleton") if k not in data]
            if missing:
                raise DataError(f"{path}: missing arrays {missing}; needs actor, reactor, fps, skeleton")
            actor, reactor = data["actor"], data["reactor"]
            fps, desc = float(data["fps"]), str(data["skeleton"])
    except DataError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(f"{path}: not a readable .npz pair file: {exc}") from None
    try:
        names = json.loads(desc)["joint_names"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise DataError(f"{path}: 'skeleton' must be the JSON of Skeleton.describe()") from None
    lookup = {n: i for i, n in enumerate(names)}
    absent = [n for n in skeleton.joint_names if n not in lookup]
    if absent:
        raise DataError(f"{path}: skeleton mismatch: the file's skeleton lacks joints that "
                        f"skeleton {skeleton.name!r} needs: {absent}")
    for who, arr in (("actor", actor), ("reactor", reactor)):
        if arr.ndim != 3 or arr.shape[1:] != (len(names), 3):
            raise DataError(f"{path}: {who} has shape {arr.shape}, the file's skeleton needs "
                            f"(frames, {len(names)}, 3)")
    if len(actor) != len(reactor):
        raise DataError(f"{path}: actor has {len(actor)} frames, reactor {len(reactor)}")
    if fps <= 0:
        raise DataError(f"{path}: fps must be positive, got {fps}")
    pick = [lookup[n] for n in skeleton.joint_names]
    return Take(path.stem, actor[:, pick].astype(np.float64), reactor[:, pick].astype(np.float64), fps)


def load_npz_pairs(root: str, skeleton: Skeleton) -> list[Take]:
    """Every `.npz` pair under root (or root itself when it is a file)."""
    base = _resolve(root)
    files = [base] if base.is_file() else sorted(base.rglob("*.npz"))
    if not files:
        raise DataError(f"no .npz pair files under {base}")
    return [load_pair_npz(f, skeleton) for f in files]


def load_somof(root: str, skeleton: Skeleton) -> list[Take]:
    """Each SoMoF 3DPW window as a take (research data: evaluation and tests only)."""
    arr = somof_windows(_resolve(root), skeleton)
    return [Take(f"somof_{w:03d}", arr[w, 0], arr[w, 1], SOMOF_FPS) for w in range(len(arr))]


def load_takes(cfg: DataConfig, skeleton: Skeleton) -> list[Take]:
    """All takes of the configured format, in metres, first frame dropped when configured."""
    if cfg.format == "cmu_pairs":
        takes = load_cmu_pairs(cfg.root, skeleton, cfg.bvh_scale)
    elif cfg.format == "remocap":
        takes = load_remocap(cfg.root, skeleton, cfg.bvh_scale)
    elif cfg.format == "npz":
        takes = load_npz_pairs(cfg.root, skeleton)
    elif cfg.format == "somof":
        takes = load_somof(cfg.root, skeleton)
    else:
        raise ConfigError(f"data.format {cfg.format!r} is unknown; choose one of {list(FORMATS)}")
    if cfg.drop_first_frame:
        takes = [Take(t.name, t.a[1:], t.b[1:], t.fps) for t in takes]
    for t in takes:
        _check_size(t, cfg)
    return takes


def _check_size(take: Take, cfg: DataConfig) -> None:
    """Refuse data whose people are not human-sized in metres (usually a wrong unit)."""
    for who, arr in (("a", take.a), ("b", take.b)):
        if not np.isfinite(arr).all():
            raise DataError(f"take {take.name}: person {who} has NaN or inf positions")
        extent = np.median(np.linalg.norm(arr.max(1) - arr.min(1), axis=-1)) if len(arr) else 0.0
        if not 0.4 < extent < 4.0:
            hint = (f"set data.bvh_scale (metres per BVH unit; now {cfg.bvh_scale})"
                    if cfg.format in ("cmu_pairs", "remocap") else "positions must be in metres")
            raise DataError(f"take {take.name}: person {who} spans {extent:.3f} m, not a human "
                            f"size; {hint}")


# ---- splitting -----------------------------------------------------------------------------
def _span(cfg: DataConfig, fps: float) -> tuple[float, float]:
    """(source frames per model frame, source frames covered by one window)."""
    step = fps / cfg.fps
    return step, (cfg.window - 1) * step


def split_takes(takes: list[Take], cfg: DataConfig) -> tuple[list[Segment], list[Segment]]:
    """Cut every take into train and held-out segments (source frames, disjoint)."""
    train, val = [], []

    def seg(t: Take, lo: int, hi: int) -> Segment:
        return Segment(t.name, lo, t.a[lo:hi], t.b[lo:hi], t.fps)

    if cfg.holdout == "time":
        for t in takes:
            n = len(t.a)
            h0 = int(round(cfg.holdout_start * n))
            h1 = min(n, int(round((cfg.holdout_start + cfg.holdout_fraction) * n)))
            train += [seg(t, lo, hi) for lo, hi in ((0, h0), (h1, n)) if hi > lo]
            if h1 > h0:
                val.append(seg(t, h0, h1))
    else:
        def block(t: Take) -> int:  # source frames one window touches
            return int(np.ceil(_span(cfg, t.fps)[1] - 1e-9)) + 1

        blocks = [(ti, k * block(t)) for ti, t in enumerate(takes) for k in range(len(t.a) // block(t))]
        count = int(round(cfg.holdout_fraction * len(blocks)))
        count = min(max(count, 1 if len(blocks) > 1 else 0), max(len(blocks) - 1, 0))
        held: dict[int, list[int]] = {}
        for i in np.random.default_rng(cfg.seed).permutation(len(blocks))[:count]:
            held.setdefault(blocks[i][0], []).append(blocks[i][1])
        for ti, t in enumerate(takes):
            lo, length = 0, block(t)
            for start in sorted(held.get(ti, [])):
                val.append(seg(t, start, start + length))
                if start > lo:
                    train.append(seg(t, lo, start))
                lo = start + length
            if len(t.a) > lo:
                train.append(seg(t, lo, len(t.a)))
    return train, val


def _window_starts(segment: Segment, cfg: DataConfig, phases: bool) -> list[float]:
    """Start frames (source frames, within the segment) of all windows that fit."""
    step, span = _span(cfg, segment.fps)
    last = len(segment.a) - 1 - span
    if last < -1e-6:
        return []
    count = max(1, int(np.floor(step + 1e-6))) if phases else 1
    hop = cfg.stride * step
    return [p + k * hop for p in range(count) if p <= last + 1e-6
            for k in range(int(np.floor((last - p) / hop + 1e-6)) + 1)]


# ---- augmentation --------------------------------------------------------------------------
def mirror_positions(positions: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Left/right mirror image of (..., J, 3) world positions (swap sides, negate X)."""
    out = np.array(positions[..., skeleton.mirror_permutation, :], dtype=np.float64)
    out[..., 0] *= -1.0
    return out


def rotate_yaw(positions: np.ndarray, radians: float) -> np.ndarray:
    """Rotate (..., 3) positions about the vertical (+Y) axis."""
    c, s = np.cos(radians), np.sin(radians)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.asarray(positions) @ rot.T


# ---- the dataset ---------------------------------------------------------------------------
class PairDataset(torch.utils.data.Dataset):
    """Windows of (actor, reactor) in model space; augmentation draws from torch's RNG."""

    def __init__(self, segments: list[Segment], cfg: DataConfig, skeleton: Skeleton, split: str,
                 solo: bool = False):
        self.cfg, self.skeleton, self.split, self.solo = cfg, skeleton, split, solo
        self.segments = segments
        self.augment = split == "train"
        roles = (False, True) if cfg.swap_roles and not solo else (False,)
        self.items = [(i, start, swapped) for i, s in enumerate(segments)
                      for start in _window_starts(s, cfg, phases=split == "train")
                      for swapped in roles]

    def __len__(self) -> int:
        return len(self.items)

    def world_window(self, index: int, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Un-augmented (actor, reactor) world positions (N, J, 3) of one item."""
        seg_i, start, swapped = self.items[index]
        seg = self.segments[seg_i]
        step, _ = _span(self.cfg, seg.fps)
        times = start + step * speed * np.arange(self.cfg.window)
        a, b = sample_at(seg.a, times), sample_at(seg.b, times)
        return (b, a) if swapped else (a, b)

    def info(self, index: int) -> dict:
        """Where an item comes from: take, start (s, after a dropped first frame), roles swapped."""
        seg_i, start, swapped = self.items[index]
        seg = self.segments[seg_i]
        return {"take": seg.take, "start_s": (seg.lo + start) / seg.fps, "swapped": swapped}

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        if not self.augment:
            actor, reactor = self.world_window(index)
            return self._normalize(actor, reactor, 0.0)
        rng = np.random.default_rng(int(torch.randint(0, 2**62, (1,)).item()))
        speed = 1.0
        if cfg.time_warp > 0:
            seg_i, start, _ = self.items[index]
            seg = self.segments[seg_i]
            _, span = _span(cfg, seg.fps)
            # Slower or faster with equal odds; faster only as far as the segment reaches.
            top = min(1.0 + cfg.time_warp, (len(seg.a) - 1 - start) / span if span > 0 else 1.0)
            speed = rng.uniform(1.0 - cfg.time_warp, 1.0) if rng.random() < 0.5 else \
                rng.uniform(1.0, max(top, 1.0))
        actor, reactor = self.world_window(index, speed)
        if cfg.time_reverse > 0 and not self.solo and rng.random() < cfg.time_reverse:
            actor, reactor = actor[::-1].copy(), reactor[::-1].copy()
        if cfg.mirror and rng.random() < 0.5:
            actor, reactor = mirror_positions(actor, self.skeleton), mirror_positions(reactor, self.skeleton)
        if self.solo:  # no partner to face: any facing, anywhere near the origin
            radius, angle = cfg.solo_offset * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
            shift = np.array([radius * np.cos(angle), 0.0, radius * np.sin(angle)])
            return self._normalize(actor, reactor, rng.uniform(-np.pi, np.pi), shift)
        jitter = np.radians(rng.uniform(-cfg.yaw_degrees, cfg.yaw_degrees)) if cfg.yaw else 0.0
        return self._normalize(actor, reactor, jitter)

    def _normalize(self, actor: np.ndarray, reactor: np.ndarray, jitter: float,
                   shift: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        # solo windows: the person's own frame (the actor arrays are zeros, actor_present 0)
        frame = window_frame(reactor if self.solo else actor, self.skeleton, self.cfg.origin)
        origin = frame.origin if shift is None else frame.origin + shift
        frame = WindowFrame(origin, frame.yaw + jitter)
        rb, rh = to_model(reactor, frame, self.skeleton)
        if self.solo:
            ab, ah = np.zeros_like(rb), np.zeros_like(rh)
        else:
            ab, ah = to_model(actor, frame, self.skeleton)
        # the actor root's path in the window frame: world velocities for the foot loss
        root = ((frame.origin - frame.origin[:1]) @ frame.rotation.T).astype(np.float32)
        return {"actor_body": torch.from_numpy(ab), "actor_hands": torch.from_numpy(ah),
                "reactor_body": torch.from_numpy(rb), "reactor_hands": torch.from_numpy(rh),
                "actor_root": torch.from_numpy(root),
                "actor_present": torch.tensor(0.0 if self.solo else 1.0)}

    def fit_stats(self) -> tuple[Stats, Stats | None]:
        """Per-joint body (and hand) statistics over this training split, mirrored copies included."""
        return stats_from_samples([self.stat_samples()], self.skeleton)

    def stat_samples(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """(bodies, hands) model-space windows of the people present, for `stats_from_samples`."""
        if self.split != "train":
            raise DataError("fit_stats must run on the training split (held-out data must not "
                            "shape the model)")
        bodies, hands = [], []
        place = np.random.default_rng(self.cfg.seed + 1)
        picks = range(len(self))
        if len(self) > _STATS_ITEMS:  # a seeded subset is plenty for means and stds
            picks = np.random.default_rng(self.cfg.seed).choice(len(self), _STATS_ITEMS, replace=False)
        for i in picks:
            actor, reactor = self.world_window(i)
            pairs = [(actor, reactor)]
            if self.cfg.mirror:
                pairs.append((mirror_positions(actor, self.skeleton),
                              mirror_positions(reactor, self.skeleton)))
            for a, r in pairs:
                if self.solo:  # the placements training draws (seeded here)
                    radius, angle = self.cfg.solo_offset * np.sqrt(place.random()), place.uniform(-np.pi, np.pi)
                    shift = np.array([radius * np.cos(angle), 0.0, radius * np.sin(angle)])
                    sample = self._normalize(a, r, place.uniform(-np.pi, np.pi), shift)
                else:
                    sample = self._normalize(a, r, 0.0)
                people = ("reactor",) if self.solo else ("actor", "reactor")
                bodies += [sample[f"{w}_body"].numpy() for w in people]
                hands += [sample[f"{w}_hands"].numpy() for w in people]
        return bodies, hands

    def summary(self) -> str:
        """One line: split, windows, takes."""
        takes = sorted({s.take for s in self.segments})
        return (f"{'solo ' if self.solo else ''}{self.split}: {len(self)} windows of {self.cfg.window} frames at "
                f"{self.cfg.fps:g} fps from {len(self.segments)} segment(s) of {len(takes)} take(s)")


def stats_from_samples(parts: list[tuple[list[np.ndarray], list[np.ndarray]]],
                       skeleton: Skeleton, body_layout=None) -> tuple[Stats, Stats | None]:
    """Body (and hand) statistics over the `stat_samples` of one or more training datasets.

    body_layout: the network's layout of model-space bodies (`ReMoS.network_layout`), if not identity.
    """
    bodies = np.stack([b for bodies, _ in parts for b in bodies])
    body = Stats.fit(body_layout(bodies) if body_layout is not None else bodies)
    hand = Stats.fit(np.stack([h for _, hands in parts for h in hands])) if skeleton.num_hand else None
    return body, hand


def solo_datasets(cfg: DataConfig, skeleton: Skeleton) -> tuple[PairDataset, PairDataset]:
    """(train, val) reactor-only datasets from `data.solo_root`; val = the `solo_holdout` trials."""
    if not cfg.solo_root:
        raise ConfigError("data.solo_root is empty: name the single-person data folder")
    try:
        takes = load_solo_takes(cfg.solo_root, skeleton)
    except SingleDataError as exc:
        raise DataError(str(exc)) from None
    held = {trial_key(n) for n in cfg.solo_holdout}
    unknown = sorted(held - {trial_key(t.name) for t in takes})
    if unknown or not held:
        raise ConfigError(f"data.solo_holdout must name trials under {cfg.solo_root} to hold out "
                          f"(file stems); unknown: {unknown}")
    segs = {False: [], True: []}
    for t in takes:
        segs[trial_key(t.name) in held].append(Segment(t.name, 0, t.positions, t.positions, t.fps))
    train = PairDataset(segs[False], cfg, skeleton, "train", solo=True)
    val = PairDataset(segs[True], cfg, skeleton, "val", solo=True)
    if len(train) == 0 or len(val) == 0:
        raise DataError(f"single-person data gives {len(train)} training and {len(val)} held-out "
                        f"windows of {cfg.window} frames; both must be non-empty")
    return train, val


def _check_config(cfg: DataConfig) -> None:
    if cfg.format not in FORMATS:
        raise ConfigError(f"data.format {cfg.format!r} is unknown; choose one of {list(FORMATS)}")
    if cfg.origin not in ORIGINS:
        raise ConfigError(f"data.origin {cfg.origin!r} is unknown; choose one of {list(ORIGINS)}")
    if cfg.holdout not in ("time", "windows"):
        raise ConfigError(f"data.holdout must be 'time' or 'windows', not {cfg.holdout!r}")
    if cfg.window < 2 or cfg.stride < 1 or cfg.fps <= 0:
        raise ConfigError("data.window must be >= 2, data.stride >= 1 and data.fps > 0")
    if not 0.0 < cfg.holdout_fraction < 1.0:
        raise ConfigError("data.holdout_fraction must be in (0, 1)")
    if cfg.holdout == "time" and not 0.0 <= cfg.holdout_start <= 1.0 - cfg.holdout_fraction + 1e-9:
        raise ConfigError("data.holdout_start must be in [0, 1 - holdout_fraction]")
    if not 0.0 <= cfg.time_warp < 0.5 or cfg.yaw_degrees < 0 or cfg.bvh_scale <= 0:
        raise ConfigError("data.time_warp must be in [0, 0.5), data.yaw_degrees >= 0, "
                          "data.bvh_scale > 0")
    if not 0.0 <= cfg.time_reverse <= 1.0:
        raise ConfigError(f"data.time_reverse must be a share in [0, 1], not {cfg.time_reverse}")


def build_datasets(data_config: DataConfig, skeleton: Skeleton) -> tuple[PairDataset, PairDataset]:
    """(train, val) datasets for a config; both non-empty or a DataError that says why."""
    _check_config(data_config)
    takes = load_takes(data_config, skeleton)
    train_segs, val_segs = split_takes(takes, data_config)
    train = PairDataset(train_segs, data_config, skeleton, "train")
    val = PairDataset(val_segs, data_config, skeleton, "val")
    for ds, segs in ((train, train_segs), (val, val_segs)):
        if len(ds) == 0:
            lengths = ", ".join(f"{s.take}: {len(s.a) / s.fps * data_config.fps:.1f}" for s in segs)
            raise DataError(
                f"too few frames for one {ds.split} window of {data_config.window} frames at "
                f"{data_config.fps:g} fps; {ds.split} segments have (model frames) "
                f"[{lengths or 'none'}]. Lower data.window, or change data.holdout_fraction / "
                "data.holdout_start, or add longer takes.")
    return train, val
