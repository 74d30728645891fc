"""Predictors compared in the evaluation: ReMoS (via its sampler) and simple baselines.

Every predictor maps one actor window in normalized model space to K reactor samples in
the same space: `predict(actor_body (N, J_B, 3), actor_hands (N, J_H, 3), samples, seed)
-> (reactor_body (K, N, J_B, 3), reactor_hands (K, N, J_H, 3))`. Deterministic predictors
return K identical copies (their Multimodality is then 0, as it should be).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from ..config import SamplerConfig
from .features import dataset_arrays
from ..normalization import WindowFrame, to_model, to_world


class Predictor(Protocol):
    """Anything that produces reactor samples for a normalized actor window."""

    stochastic: bool
    hands: bool  # False: the hand output is not trained and must not be scored

    def predict(self, actor_body: np.ndarray, actor_hands: np.ndarray, samples: int = 1,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(K, N, J_B, 3), (K, N, J_H, 3) reactor samples in normalized model space."""


def _repeat(x: np.ndarray, samples: int) -> np.ndarray:
    return np.repeat(np.asarray(x, np.float32)[None], samples, axis=0)


def _check_actor(actor_body: np.ndarray, joints: int, frames: int | None = None) -> np.ndarray:
    a = np.asarray(actor_body, np.float32)
    if a.ndim != 3 or a.shape[1:] != (joints, 3):
        raise ValueError(f"actor body must be (frames, {joints}, 3); got {a.shape}")
    if frames is not None and a.shape[0] != frames:
        raise ValueError(f"this baseline was built from {frames}-frame training windows; "
                         f"the query has {a.shape[0]} frames")
    return a


class NearestNeighbour:
    """The reactor of the training window whose actor body is closest (MPJPE over actor joints)."""

    stochastic = False
    hands = True

    def __init__(self, train_dataset=None, arrays: dict[str, np.ndarray] | None = None):
        data = arrays if arrays is not None else dataset_arrays(train_dataset)
        self.actor_body = data["actor_body"].astype(np.float32)
        self.reactor_body = data["reactor_body"].astype(np.float32)
        self.reactor_hands = data["reactor_hands"].astype(np.float32)

    def nearest(self, actor_body: np.ndarray) -> int:
        """Index of the training window whose actor body has the smallest MPJPE to the query."""
        a = _check_actor(actor_body, self.actor_body.shape[2], self.actor_body.shape[1])
        err = np.linalg.norm(self.actor_body - a[None], axis=-1).mean(axis=(1, 2))
        return int(np.argmin(err))

    def predict(self, actor_body, actor_hands, samples=1, seed=0):
        """The nearest training window's reactor, K times."""
        i = self.nearest(actor_body)
        return _repeat(self.reactor_body[i], samples), _repeat(self.reactor_hands[i], samples)


class StaticMeanPose:
    """The mean training reactor pose (normalized space), held on every frame."""

    stochastic = False
    hands = True

    def __init__(self, train_dataset=None, arrays: dict[str, np.ndarray] | None = None):
        data = arrays if arrays is not None else dataset_arrays(train_dataset)
        # Mean over windows and frames; hands may have zero joints (body-only skeletons).
        self.mean_body = data["reactor_body"].mean(axis=(0, 1))
        self.mean_hands = data["reactor_hands"].mean(axis=(0, 1))

    def predict(self, actor_body, actor_hands, samples=1, seed=0):
        """The mean pose repeated over the query's frames, K times."""
        a = _check_actor(actor_body, self.mean_body.shape[0])
        n = a.shape[0]
        body = np.repeat(self.mean_body[None], n, axis=0)
        hands = np.repeat(self.mean_hands[None], n, axis=0)
        return _repeat(body, samples), _repeat(hands, samples)


def trained_stages(model) -> set[str]:
    """Stages a checkpoint really trained (the trainer's record), else those its config names."""
    info = getattr(model, "checkpoint_extra", {}) or {}
    stages = info.get("train", {}).get("stages") if isinstance(info.get("train"), dict) else None
    if isinstance(stages, dict) and stages:
        return set(stages)
    return set(model.config.train.stages)


def identity_frame(frames: int) -> WindowFrame:
    """The window frame of an already normalized window: origin 0 on every frame, yaw 0."""
    return WindowFrame(origin=np.zeros((frames, 3)), yaw=0.0)


class SamplerPredictor:
    """A ReMoS checkpoint (diffusion or the 'w/o diffusion' regressor) driven by its sampler.

    The sampler takes world positions. A normalized window is itself a valid world (actor
    root at the origin on every frame, facing +Z on frame 0), so the window is reassembled
    with an identity WindowFrame, sampled, and the world result normalized back with the
    same identity frame (exact: `to_model` inverts `to_world`).
    """

    def __init__(self, checkpoint_path: str | Path | None, sampler_config: SamplerConfig | None = None,
                 device: str = "auto", model=None,
                 progress: Callable[[object], None] | None = None):
        from ..checkpoint import load_checkpoint
        from ..sampler import ReactionSampler

        if model is None:
            if checkpoint_path is None:
                raise ValueError("SamplerPredictor needs a checkpoint path or a model")
            model = load_checkpoint(checkpoint_path)
        self.model = model
        self.skeleton = model.skeleton
        self.sampler = ReactionSampler(model, sampler_config, device=device)
        self.config = self.sampler.config
        self.stochastic = model.objective != "regression"
        self.hands = model.hand is not None and "hand" in trained_stages(model)
        self.progress = progress

    @property
    def label(self) -> str:
        """How this predictor samples, e.g. 'DDPM-500', 'DDIM-50' or 'one forward pass'."""
        if not self.stochastic:
            return "one forward pass"
        return f"{self.config.method.upper()}-{self.sampler.steps_per_stage()}"

    takes_frame = True  # predict() accepts the window's world frame

    def predict(self, actor_body, actor_hands, samples=1, seed=0, frame: WindowFrame | None = None):
        """K sampler variations for the window (seeded), in normalized model space.

        frame: the window's world frame; with it the sampler sees the actor's real world path
        and height (models whose `data.origin` is not per-frame need them).
        """
        skel = self.skeleton
        a_body = _check_actor(actor_body, skel.num_body)
        a_hands = np.asarray(actor_hands, np.float32).reshape(a_body.shape[0], skel.num_hand, 3)
        frame = frame or identity_frame(a_body.shape[0])
        actor_world = to_world(a_body, a_hands, frame, skel)
        run = self.sampler.run(actor_world, variations=samples if self.stochastic else 1, seed=seed)
        for step in run:
            if self.progress is not None:
                self.progress(step)
        body, hands = to_model(run.result, frame, skel)
        if not self.stochastic and samples > 1:
            body, hands = np.repeat(body, samples, axis=0), np.repeat(hands, samples, axis=0)
        return body, hands
