"""Cascaded sampling: body (with spatial guidance) -> interaction masks -> hands.

`ReactionSampler.run` returns a `SamplingRun`: iterate it to advance one denoising step at a
time (it yields `Progress`), stop iterating to cancel, read `.result` when it is exhausted.
Constraints (pins: some joints on all frames; keyframes: all joints on some frames) are in
world model space and are met exactly: at every step the known entries of the predicted x0
are replaced by the targets and x_t gets the forward-noised targets (appendix A.4).
Clips longer than the model's window are cut into overlapping windows; each window after
the first is constrained on its overlap by the previous window's output, so there is no seam.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Iterator

import numpy as np
import torch

from .config import SamplerConfig
from .devices import resolve_device
from .diffusion import make_scheduler
from .model import ReMoS, interaction_masks
from .normalization import WindowFrame, check_positions, to_model, to_world, window_frame


@dataclass(frozen=True)
class Progress:
    """One finished denoising step: stage ('body'/'hand'), 1-based step over all windows."""

    stage: str
    step: int
    total: int
    window: int = 0
    windows: int = 1


@dataclass
class Constraints:
    """Known reactor joints: mask (N, J) bool and world positions (N, J, 3) (Y-up metres)."""

    mask: np.ndarray
    positions: np.ndarray

    @classmethod
    def pins(cls, joints: list[int], positions: np.ndarray) -> "Constraints":
        """Pose completion: the given joints on every frame."""
        mask = np.zeros(positions.shape[:2], dtype=bool)
        mask[:, joints] = True
        return cls(mask, positions)

    @classmethod
    def keyframes(cls, frames: list[int], positions: np.ndarray) -> "Constraints":
        """In-betweening: all joints on the given frames."""
        mask = np.zeros(positions.shape[:2], dtype=bool)
        mask[frames, :] = True
        return cls(mask, positions)

    def merged(self, other: "Constraints | None") -> "Constraints":
        """Union of two constraint sets (other wins where both constrain a joint)."""
        if other is None:
            return self
        pos = np.where(other.mask[..., None], other.positions, self.positions)
        return Constraints(self.mask | other.mask, pos)

    def validate(self, frames: int, joints: int) -> None:
        """Raise ValueError unless the constraint fits a clip of `frames` x `joints`."""
        mask, pos = np.asarray(self.mask), np.asarray(self.positions)
        if mask.dtype != bool:
            raise ValueError("constraint mask must be boolean (N, J)")
        if mask.ndim != 2 or mask.shape[1] != joints:
            raise ValueError(f"constraint mask must have shape (frames, {joints}); got {mask.shape}")
        if mask.shape[0] != frames:
            raise ValueError(f"constraints cover {mask.shape[0]} frames but the actor clip has "
                             f"{frames}: constraints must lie inside the clip, one row per frame")
        if pos.shape != mask.shape + (3,):
            raise ValueError(f"constraint positions must have shape {mask.shape + (3,)}; got {pos.shape}")
        if not np.isfinite(pos[mask]).all():
            raise ValueError("constraint positions contain NaN or inf on constrained joints")


def window_starts(frames: int, window: int, overlap: int) -> list[int]:
    """Start frames of overlapping windows covering `frames` (the last one flush with the end)."""
    if frames <= window:
        return [0]
    hop = max(window - overlap, 1)
    starts = list(range(0, frames - window, hop))
    starts.append(frames - window)
    return starts


class ReactionSampler:
    """Drives a ReMoS model: one object per model/config/device, reusable across runs."""

    def __init__(self, model: ReMoS, config: SamplerConfig | None = None, device: str = "auto"):
        self.config = config or model.config.sampler
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        if self.config.guidance_kind == "official" and not hasattr(model, "guide_sample"):
            raise ValueError("sampler.guidance_kind 'official' needs a model of the official family")
        if self.config.window_overlap >= model.window:
            raise ValueError(f"sampler.window_overlap={self.config.window_overlap} must be smaller "
                             f"than the model window ({model.window} frames)")

    def steps_per_stage(self) -> int:
        """Denoising steps each stage runs per window."""
        if self.model.objective == "regression":
            return 1
        return self.model.schedule.num_steps if self.config.method == "ddpm" else self.config.steps

    def run(self, actor_world: np.ndarray, constraints: Constraints | None = None,
            variations: int = 1, seed: int = 0) -> "SamplingRun":
        """Prepare a run for an actor clip (N, J, 3) at the model's fps (nothing runs yet)."""
        skel = self.model.skeleton
        actor_world = np.asarray(actor_world, dtype=np.float64)
        check_positions(actor_world, skel, "actor")
        if constraints is not None:
            constraints.validate(actor_world.shape[0], skel.num_joints)
        if not isinstance(variations, (int, np.integer)) or variations < 1:
            raise ValueError(f"variations must be a positive integer, got {variations!r}")
        return SamplingRun(self, actor_world, constraints, int(variations), int(seed))


class SamplingRun:
    """An in-progress sampling: iterate for Progress, then read `.result` (K, N, J, 3)."""

    def __init__(self, sampler: ReactionSampler, actor: np.ndarray, constraints: Constraints | None,
                 variations: int, seed: int):
        self.sampler, self.actor, self.constraints = sampler, actor, constraints
        self.variations, self.seed = variations, seed
        model = sampler.model
        self.starts = window_starts(actor.shape[0], model.window, sampler.config.window_overlap)
        stages = 2 if model.hand is not None else 1
        self.total = len(self.starts) * stages * sampler.steps_per_stage()
        self.result: np.ndarray | None = None
        self._iter = self._generate()

    def __iter__(self) -> Iterator[Progress]:
        return self._iter

    def __next__(self) -> Progress:
        return next(self._iter)

    def close(self) -> None:
        """Stop the run (cancel); `.result` stays None."""
        self._iter.close()

    def run_to_end(self) -> np.ndarray:
        """Advance to the end and return the result."""
        for _ in self._iter:
            pass
        return self.result

    # ---- internals -----------------------------------------------------------------------
    def _generators(self) -> list[torch.Generator]:
        dev = self.sampler.device
        return [torch.Generator(device=dev).manual_seed(self.seed + k) for k in range(self.variations)]

    def _randn(self, gens, shape) -> torch.Tensor:
        dev = self.sampler.device
        return torch.stack([torch.randn(shape, generator=g, device=dev) for g in gens])

    def _generate(self) -> Iterator[Progress]:
        model = self.sampler.model
        skel, W, K = model.skeleton, model.window, self.variations
        N = self.actor.shape[0]
        out = np.zeros((K, N, skel.num_joints, 3), dtype=np.float64)
        gens = self._generators()
        counter = [0]
        for wi, start in enumerate(self.starts):
            length = min(W, N - start)
            actor_w = self.actor[start:start + length]
            mask = np.zeros((W, skel.num_joints), dtype=bool)
            targets = np.zeros((K, W, skel.num_joints, 3))
            if self.constraints is not None:
                mask[:length] = self.constraints.mask[start:start + length]
                targets[:, :length] = self.constraints.positions[start:start + length]
            if wi > 0:  # the overlap with the previous window's output
                prev_end = self.starts[wi - 1] + W
                shared = max(0, min(prev_end, N) - start)
                mask[:shared] = True
                targets[:, :shared] = out[:, start:start + shared]
            if length < W:  # short clip: hold the last actor pose; the padding is cropped
                actor_w = np.concatenate([actor_w, np.repeat(actor_w[-1:], W - length, axis=0)])
            frame = window_frame(actor_w, skel)
            if not model.canonical_yaw:  # e.g. the released networks: translation only
                frame = replace(frame, yaw=0.0)
            body, hands = yield from self._sample_window(actor_w, frame, mask, targets, gens, wi, counter)
            world = to_world(body, hands, frame, skel)
            out[:, start:start + length] = world[:, :length]
        self.result = out.astype(np.float32)

    def _sample_window(self, actor_w, frame: WindowFrame, mask, targets, gens, wi, counter):
        model, cfg, skel = self.sampler.model, self.sampler.config, self.sampler.model.skeleton
        dev, K = self.sampler.device, self.variations
        actor_body, actor_hands = to_model(actor_w, frame, skel)
        a_body = torch.as_tensor(actor_body, device=dev)[None].expand(K, -1, -1, -1)
        body_mask = mask[:, skel.body_indices]
        body_targets, _ = to_model(targets, frame, skel)
        body = yield from self._denoise_stage(
            "body", a_body, torch.as_tensor(body_mask, device=dev), torch.as_tensor(body_targets, device=dev),
            gens, wi, counter, context=None, q_mask=None, k_mask=None, guide=cfg.guidance > 0)
        hands = np.zeros((K, actor_w.shape[0], 0, 3), dtype=np.float32)
        if model.hand is not None:
            # hand targets are relative to the reactor's own (generated) wrists
            body_np = body.cpu().numpy()
            world_body = to_world(body_np, np.zeros((K, actor_w.shape[0], skel.num_hand, 3)), frame, skel)
            wrists = world_body[:, :, skel.body_indices[skel.hand_wrist_in_body]]
            rel = (targets[:, :, skel.hand_indices] - wrists) @ frame.rotation.T
            a_hands = torch.as_tensor(actor_hands, device=dev)[None].expand(K, -1, -1, -1)
            q_mask, k_mask = model.hand_masks(a_body, body)
            context = model.hand_context(model.standardize("body", body))
            hands_t = yield from self._denoise_stage(
                "hand", a_hands, torch.as_tensor(mask[:, skel.hand_indices], device=dev),
                torch.as_tensor(rel, dtype=torch.float32, device=dev), gens, wi, counter,
                context=context, q_mask=q_mask, k_mask=k_mask, guide=False)
            hands = hands_t.cpu().numpy()
        return body.cpu().numpy(), hands

    @torch.no_grad()
    def _denoise_stage(self, stage, actor, mask, targets, gens, wi, counter, *, context, q_mask,
                       k_mask, guide):
        model, cfg = self.sampler.model, self.sampler.config
        net = model.stage_network(stage)
        memory = net.encode_actor(model.standardize(stage, actor), cache=cfg.cache, precision=cfg.precision)
        targets_std = model.standardize(stage, targets)
        has_mask = bool(mask.any())
        shape = targets.shape[1:]
        K = actor.shape[0]
        windows = len(self.starts)

        def predict(x_t, t):
            tt = torch.full((K,), t, device=x_t.device, dtype=torch.long)
            x0 = model.unstandardize(stage, net.denoise(x_t, tt, memory, context, q_mask, k_mask))
            if guide and cfg.guidance_kind == "remos":
                x0 = spatial_guidance(x0, actor, model.skeleton, cfg.guidance, cfg.contact_threshold)
            if has_mask:
                x0 = torch.where(mask[None, ..., None], targets, x0)
            return model.standardize(stage, x0)

        if model.objective == "regression":
            x0 = predict(torch.zeros((K,) + tuple(shape), device=actor.device), model.schedule.num_steps - 1)
            counter[0] += 1
            yield Progress(stage, counter[0], self.total, wi, windows)
            return model.unstandardize(stage, x0)
        sched = make_scheduler(cfg.method, model.schedule, cfg.steps, cfg.eta)
        x_t = self._randn(gens, shape)
        if has_mask:
            x_t = torch.where(mask[None, ..., None], sched.add_noise(targets_std, self._randn(gens, shape),
                                                                     sched.timesteps[0]), x_t)
        x0 = None
        for t in sched.timesteps:
            x0 = predict(x_t, t)
            x_t = self._step(sched, x0, t, x_t, gens)
            if guide and cfg.guidance_kind == "official":  # the release guides the sample, not x0
                x_t = model.guide_sample(x_t, model.unstandardize(stage, x0), actor, cfg.guidance)
            t_prev = sched.previous(t)
            if has_mask and t_prev >= 0:
                noised = sched.add_noise(targets_std, self._randn(gens, shape), t_prev)
                x_t = torch.where(mask[None, ..., None], noised, x_t)
            counter[0] += 1
            yield Progress(stage, counter[0], self.total, wi, windows)
        return model.unstandardize(stage, x0)

    def _step(self, sched, x0, t, x_t, gens):
        if not sched.stochastic:  # no noise drawn: one call on the batch (multistep solvers need it)
            return sched.step(x0, t, x_t)[0]
        # per-variation generators keep variation k equal to a single run with seed + k
        prevs = [sched.step(x0[k:k + 1], t, x_t[k:k + 1], generator=g)[0] for k, g in enumerate(gens)]
        return torch.cat(prevs)


def spatial_guidance(x0: torch.Tensor, actor: torch.Tensor, skeleton, strength: float,
                     threshold: float) -> torch.Tensor:
    """Eq. 11: x0 <- x0 - strength * grad G, G = sum of squared distances between the
    reactor's interacting arm and the actor's nearest interacting arm (metres)."""
    a_flag, r_flag = interaction_masks(actor, x0, skeleton, threshold)        # (K, N, 2)
    arms = torch.as_tensor(skeleton.arms_in_body, device=x0.device)          # (2, A)
    wrists = torch.as_tensor(skeleton.wrists_in_body, device=x0.device)
    rw, aw = x0[:, :, wrists], actor[:, :, wrists]                           # (K, N, 2, 3)
    dist = torch.cdist(rw, aw)                                               # (K, N, 2r, 2a)
    dist = dist.masked_fill(a_flag[:, :, None, :] < 0.5, float("inf"))
    partner = dist.argmin(dim=-1)                                            # (K, N, 2)
    active = r_flag * torch.isfinite(dist.min(dim=-1).values).to(x0.dtype)    # (K, N, 2)
    out = x0.clone()
    for side in range(2):
        phi_hat = x0[:, :, arms[side]]                                       # (K, N, A, 3)
        phi = torch.gather(actor[:, :, arms], 2,
                           partner[:, :, side, None, None, None].expand(-1, -1, 1, arms.shape[1], 3)).squeeze(2)
        grad = 2.0 * (phi_hat - phi) * active[:, :, side, None, None]
        out[:, :, arms[side]] = phi_hat - strength * grad
    return out
