"""A learned motion embedding for FID, Diversity and Multimodality (paper Sec. 5.3).

The paper measures distribution metrics in a learned embedding space. We train a small
one on the TRAINING split only: a temporal-conv tower over a reactor window (body joints
or hand joints, normalized model space, standardized with training statistics), pooled
over time into D features. Two self-supervised objectives make the features mean
something about reactions: (1) autoencoding the reactor window from its features, and
(2) contrastive actor/reactor matching (InfoNCE against a tower over the actor's joints),
so that a reaction that does not fit its actor lands elsewhere. `embed` uses only the
reactor tower, and its features are standardized with their mean and std over the training
windows (so a GT Diversity near sqrt(2 D) means "as spread as the training set"). Checkpoints hold tensors and plain data only (loaded with weights_only=True).
"""
from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

FORMAT = "remos-feature-encoder"
VERSION = 2
PARTS = {"body": ("reactor_body", "actor_body"), "hands": ("reactor_hands", "actor_hands")}
KEYS = ("actor_body", "actor_hands", "reactor_body", "reactor_hands")


class FeatureEncoderError(ValueError):
    """A feature-encoder checkpoint is missing, corrupt or does not fit the data."""


@dataclass(frozen=True)
class FeatureConfig:
    """Size and optimisation of the feature encoder (part of the metric's definition)."""

    dim: int = 16          # feature size D; small because evaluation sets are small (FID needs n > D)
    hidden: int = 64
    batch_size: int = 64
    lr: float = 2e-3
    temperature: float = 0.1
    contrastive_weight: float = 1.0
    pool_passes: int = 4   # passes over the (augmenting) training dataset collected for training


@dataclass(frozen=True)
class FeatureSpec:
    """What an encoder was trained on; stored in its checkpoint and checked on use."""

    part: str
    joints: int
    actor_joints: int
    window: int
    dim: int
    hidden: int
    skeleton: str = ""
    train_windows: int = 0
    steps: int = 0
    seed: int = 0


def dataset_arrays(dataset, passes: int = 1) -> dict[str, np.ndarray]:
    """Stack every item of a dataset of dicts of tensors into arrays (W, N, J, 3) per key."""
    n = len(dataset)
    if n == 0:
        raise ValueError("the dataset has no windows")
    items = [dataset[i] for _ in range(max(1, passes)) for i in range(n)]
    missing = [k for k in KEYS if k not in items[0]]
    if missing:
        raise ValueError(f"dataset items lack {missing}; they must hold {list(KEYS)}")
    out = {}
    for key in items[0]:
        values = [np.asarray(it[key].detach().cpu().numpy() if torch.is_tensor(it[key]) else it[key])
                  for it in items]
        shapes = {v.shape for v in values}
        if key in KEYS and len(shapes) != 1:
            raise ValueError(f"dataset windows differ in shape for {key!r}: {sorted(shapes)}")
        if len(shapes) == 1:
            out[key] = np.stack(values).astype(np.float32 if values[0].dtype.kind == "f" else values[0].dtype)
    return out


class _Tower(nn.Module):
    """Temporal convolutions over per-frame joint vectors, mean+max pooled over time."""

    def __init__(self, joints: int, hidden: int, dim: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv1d(joints * 3, hidden, 5, padding=2), nn.GELU(),
            nn.Conv1d(hidden, hidden, 5, padding=2, stride=2), nn.GELU(),
            nn.Conv1d(hidden, hidden, 3, padding=1, stride=2), nn.GELU(),
        )
        self.head = nn.Linear(2 * hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv(x.flatten(2).transpose(1, 2))
        return self.head(torch.cat([h.mean(-1), h.amax(-1)], dim=-1))


class FeatureEncoder(nn.Module):
    """Reactor-window embedding (M, N, J, 3) -> (M, D); see the module docstring."""

    def __init__(self, spec: FeatureSpec):
        super().__init__()
        self.spec = spec
        self.reactor = _Tower(spec.joints, spec.hidden, spec.dim)
        self.actor = _Tower(spec.actor_joints, spec.hidden, spec.dim)
        self.decoder = nn.Sequential(nn.Linear(spec.dim, 4 * spec.hidden), nn.GELU(),
                                     nn.Linear(4 * spec.hidden, spec.window * spec.joints * 3))
        for name, j in (("mean", spec.joints), ("std", spec.joints),
                        ("actor_mean", spec.actor_joints), ("actor_std", spec.actor_joints)):
            self.register_buffer(name, torch.zeros(j, 3) if "mean" in name else torch.ones(j, 3))
        # Per-feature scale on the training windows: embeddings are reported in these units.
        self.register_buffer("feature_mean", torch.zeros(spec.dim))
        self.register_buffer("feature_std", torch.ones(spec.dim))

    def _reactor_features(self, x: torch.Tensor) -> torch.Tensor:
        return self.reactor((x - self.mean) / self.std)

    @torch.no_grad()
    def embed(self, motions: np.ndarray, batch: int = 256) -> np.ndarray:
        """Features (M, D) float64 of reactor windows (M, N, J, 3) in normalized model space."""
        m = np.asarray(motions, np.float32)
        if m.ndim != 4 or m.shape[2:] != (self.spec.joints, 3):
            raise ValueError(f"{self.spec.part} feature encoder expects (M, N, {self.spec.joints}, 3) "
                             f"motions; got {m.shape}")
        if m.shape[1] < 4:
            raise ValueError(f"windows of {m.shape[1]} frames are too short to embed (need >= 4)")
        was = self.training
        self.eval()
        out = [((self._reactor_features(torch.from_numpy(m[i:i + batch])) - self.feature_mean)
                / self.feature_std).double().numpy() for i in range(0, len(m), batch)]
        self.train(was)
        return np.concatenate(out) if out else np.zeros((0, self.spec.dim))

    def save(self, path: str | Path) -> None:
        """Write the weights, statistics and spec (plain data) atomically to path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save({"format": FORMAT, "version": VERSION, "spec": dataclasses.asdict(self.spec),
                    "state_dict": self.state_dict()}, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> "FeatureEncoder":
        """Read an encoder written by `save` (weights_only: no code is unpickled)."""
        path = Path(path)
        if not path.exists():
            raise FeatureEncoderError(f"feature encoder {path} does not exist")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # corrupt file or pickled code
            raise FeatureEncoderError(f"{path} is not a readable feature-encoder checkpoint: {exc}") from None
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise FeatureEncoderError(f"{path} is not a feature-encoder checkpoint (format {FORMAT!r})")
        if blob.get("version") != VERSION:
            raise FeatureEncoderError(f"{path} has feature-encoder version {blob.get('version')}, "
                                      f"this code reads {VERSION}; retrain it")
        try:
            enc = cls(FeatureSpec(**blob["spec"]))
            enc.load_state_dict(blob["state_dict"])
        except (TypeError, KeyError, RuntimeError) as exc:
            raise FeatureEncoderError(f"{path}: feature-encoder contents do not match: {exc}") from None
        return enc.eval()

    def check_fits(self, part: str, joints: int, skeleton: str) -> None:
        """Raise FeatureEncoderError unless this encoder was trained for this part and skeleton."""
        s = self.spec
        if s.part != part or s.joints != joints or (s.skeleton and skeleton and s.skeleton != skeleton):
            raise FeatureEncoderError(
                f"feature encoder was trained for part {s.part!r} with {s.joints} joints of skeleton "
                f"{s.skeleton!r}; this evaluation needs part {part!r}, {joints} joints, skeleton "
                f"{skeleton!r}: delete it or point --features elsewhere to retrain")


def _info_nce(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    logits = F.normalize(a, dim=-1) @ F.normalize(b, dim=-1).T / temperature
    labels = torch.arange(len(a))
    return 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))


def train_feature_encoder(train_dataset, part: str, steps: int, seed: int,
                          config: FeatureConfig | None = None, skeleton: str = "",
                          log: Callable[[str], None] | None = None,
                          arrays: dict[str, np.ndarray] | None = None) -> FeatureEncoder:
    """Train the embedding for `part` ('body' or 'hands') on training windows; deterministic per seed.

    `arrays` (from `dataset_arrays`) can be passed to reuse windows already collected.
    """
    if part not in PARTS:
        raise ValueError(f"part must be 'body' or 'hands', not {part!r}")
    if steps < 1:
        raise ValueError("feature-encoder steps must be at least 1")
    cfg = config or FeatureConfig()
    data = arrays if arrays is not None else dataset_arrays(train_dataset, cfg.pool_passes)
    reactor_key, _ = PARTS[part]
    x = torch.from_numpy(np.ascontiguousarray(data[reactor_key], np.float32))
    y = torch.from_numpy(np.concatenate([data["actor_body"], data["actor_hands"]], axis=2).astype(np.float32))
    if x.shape[2] == 0:
        raise ValueError(f"the skeleton has no {part} joints; there is nothing to embed")
    spec = FeatureSpec(part=part, joints=x.shape[2], actor_joints=y.shape[2], window=x.shape[1],
                       dim=cfg.dim, hidden=cfg.hidden, skeleton=skeleton, train_windows=len(x),
                       steps=steps, seed=seed)
    threads = torch.get_num_threads()
    # The network is tiny: one thread is as fast, and far faster on a busy CPU.
    torch.set_num_threads(1)
    try:
        return _train(x, y, spec, cfg, steps, seed, log)
    finally:
        torch.set_num_threads(threads)


def _train(x: torch.Tensor, y: torch.Tensor, spec: FeatureSpec, cfg: FeatureConfig, steps: int,
           seed: int, log: Callable[[str], None] | None) -> FeatureEncoder:
    part = spec.part
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        enc = FeatureEncoder(spec)
        for name, t in (("mean", x), ("actor_mean", y)):
            flat = t.reshape(-1, t.shape[2], 3)
            getattr(enc, name).copy_(flat.mean(0))
            getattr(enc, name.replace("mean", "std")).copy_(flat.std(0).clamp_min(1e-3))
        opt = torch.optim.Adam(enc.parameters(), lr=cfg.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
        gen = torch.Generator().manual_seed(seed)
        batch = min(cfg.batch_size, len(x))
        start = time.perf_counter()
        enc.train()
        for step in range(1, steps + 1):
            idx = torch.randperm(len(x), generator=gen)[:batch]
            xs = (x[idx] - enc.mean) / enc.std
            z = enc.reactor(xs)
            recon = F.mse_loss(enc.decoder(z), xs.flatten(1))
            loss = recon
            if batch > 1:
                za = enc.actor((y[idx] - enc.actor_mean) / enc.actor_std)
                contrast = _info_nce(z, za, cfg.temperature)
                loss = loss + cfg.contrastive_weight * contrast
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if log and (step % max(1, steps // 5) == 0 or step == steps):
                rate = step / (time.perf_counter() - start)
                log(f"features[{part}] step {step}/{steps} recon {recon.item():.4f} "
                    f"loss {loss.item():.4f} ({rate:.0f} steps/s)")
        enc.eval()
        with torch.no_grad():
            z = torch.cat([enc._reactor_features(x[i:i + 256]) for i in range(0, len(x), 256)])
            enc.feature_mean.copy_(z.mean(0))
            enc.feature_std.copy_(z.std(0).clamp_min(1e-6) if len(z) > 1 else torch.ones_like(z[0]))
    return enc
