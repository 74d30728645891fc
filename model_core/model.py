"""The ReMoS cascade: body stage -> interaction masks -> hand stage, with its statistics.

`ReMoS` holds both stage networks, the skeleton, the configs, the fps/window it was trained
for and the per-joint standardization statistics (as buffers, so they travel in the
checkpoint). Inputs and outputs of its public methods are in normalized model space
(metres, actor root at the origin, hands relative to wrists); standardization is internal.
"""
from __future__ import annotations

import torch
from torch import nn

from .config import RemosConfig
from .diffusion import NoiseSchedule
from .known_frames import draw_known_frames
from .losses import stage_losses
from .networks import StageDenoiser
from .normalization import (Stats, foot_velocity, from_foot_velocity, from_root_relative, from_window_feet,
                            root_relative, window_feet)
from .skeleton import Skeleton


def interaction_masks(actor_body: torch.Tensor, reactor_body: torch.Tensor, skeleton: Skeleton,
                      threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame hand-interaction flags (B, N, 2) for (left, right) wrists of actor, reactor.

    A wrist is interacting when it is within `threshold` metres of the nearest body joint of
    the other person (paper Sec. 3.2).
    """
    wrists = torch.as_tensor(skeleton.wrists_in_body, device=actor_body.device)

    def near(wrist_owner, other):
        w = wrist_owner[:, :, wrists]                                  # (B, N, 2, 3)
        d = torch.cdist(w, other)                                      # (B, N, 2, J_B)
        return (d.min(dim=-1).values < threshold).to(actor_body.dtype)

    return near(actor_body, reactor_body), near(reactor_body, actor_body)


def hand_token_masks(side_flags: torch.Tensor, skeleton: Skeleton) -> torch.Tensor:
    """Expand (B, N, 2) per-side flags to (B, N, J_H) per hand joint (left joints first)."""
    per = len(skeleton.hand_left)
    return torch.cat([side_flags[..., :1].expand(*side_flags.shape[:-1], per),
                      side_flags[..., 1:].expand(*side_flags.shape[:-1], per)], dim=-1)


class ReMoS(nn.Module):
    """Both stages of the cascade plus what is needed to use them."""

    canonical_yaw = True   # windows are turned so the actor faces +Z on their first frame

    def __init__(self, config: RemosConfig, skeleton: Skeleton, fps: float, window: int,
                 body_stats: Stats | None = None, hand_stats: Stats | None = None):
        super().__init__()
        if window < 4:
            raise ValueError(f"window must be at least 4 frames, got {window}")
        if config.model.family != "remos":
            raise ValueError(f"[model] family = {config.model.family!r} is not ours: official-family "
                             "models come from `python -m model_core import-official` and cannot be trained")
        self.config, self.skeleton, self.fps, self.window = config, skeleton, float(fps), int(window)
        self.objective = config.train.objective
        self.schedule = NoiseSchedule(config.diffusion)
        jb, jh = skeleton.num_body, skeleton.num_hand
        T = config.diffusion.steps
        alpha_bar = self.schedule.alphas_cumprod
        self.body = StageDenoiser(config.model, jb, jb, T, alpha_bar=alpha_bar)
        self.hand = StageDenoiser(config.model, jh, jh, T, context_features=jb * 3,
                                  alpha_bar=alpha_bar) if jh else None
        body_stats = body_stats or Stats.identity(jb)
        self.register_buffer("body_mean", torch.as_tensor(body_stats.mean, dtype=torch.float32))
        self.register_buffer("body_std", torch.as_tensor(body_stats.std, dtype=torch.float32))
        hand_stats = hand_stats or Stats.identity(jh)
        self.register_buffer("hand_mean", torch.as_tensor(hand_stats.mean, dtype=torch.float32))
        self.register_buffer("hand_std", torch.as_tensor(hand_stats.std, dtype=torch.float32))
        self.register_buffer("bones_body", torch.as_tensor(skeleton.body_bones))
        self.register_buffer("bones_hand", torch.as_tensor(skeleton.hand_bones))
        self.register_buffer("hand_wrist_rooted", torch.as_tensor(self._wrist_rooted(skeleton)))
        self.register_buffer("feet", torch.as_tensor(skeleton.feet_in_body))
        # learned "no actor" memory tokens per stage (one per actor joint, frame-encoded)
        self.null_actor = nn.ParameterDict()
        if config.model.null_actor:
            self.null_actor["body"] = nn.Parameter(torch.randn(jb, config.model.d_model) * 0.02)
            if jh:
                self.null_actor["hand"] = nn.Parameter(torch.randn(jh, config.model.d_model) * 0.02)

    @staticmethod
    def _wrist_rooted(skeleton: Skeleton):
        hand = set(skeleton.hand_names)
        return [i for i, n in enumerate(skeleton.hand_names)
                if skeleton.joint_names[skeleton.parents[skeleton.index(n)]] not in hand]

    @classmethod
    def from_config(cls, config: RemosConfig, skeleton: Skeleton, fps: float | None = None,
                    window: int | None = None) -> "ReMoS":
        """A model with random weights (fps/window default to the data config)."""
        return cls(config, skeleton, fps or config.data.fps, window or config.data.window)

    def set_stats(self, body: Stats, hand: Stats | None) -> None:
        """Install standardization statistics fitted on the training split."""
        self.body_mean.copy_(torch.as_tensor(body.mean))
        self.body_std.copy_(torch.as_tensor(body.std))
        if hand is not None and self.hand is not None:
            self.hand_mean.copy_(torch.as_tensor(hand.mean))
            self.hand_std.copy_(torch.as_tensor(hand.std))

    # ---- standardization -----------------------------------------------------------------
    def mixes_joints(self, stage: str) -> bool:
        """True when one network coordinate depends on several model-space joints (root-relative body)."""
        return stage == "body" and self.config.model.root_relative

    def network_layout(self, stage: str, x):
        """Model-space joints (..., J, 3) -> the network's layout before standardization."""
        if not self.mixes_joints(stage):
            return x
        layout = root_relative(x, self.skeleton.body_root)
        feet = self.skeleton.feet_in_body.tolist()
        if self.config.model.window_feet:
            layout = window_feet(layout, self.skeleton.body_root, feet)
        if self.config.model.foot_velocity:
            layout = foot_velocity(layout, feet)
        return layout

    def standardize(self, stage: str, x: torch.Tensor) -> torch.Tensor:
        """Metres -> standardized network space for 'body' or 'hand'."""
        mean, std = (self.body_mean, self.body_std) if stage == "body" else (self.hand_mean, self.hand_std)
        return (self.network_layout(stage, x) - mean) / std

    def unstandardize(self, stage: str, x: torch.Tensor) -> torch.Tensor:
        """Standardized network space -> metres."""
        mean, std = (self.body_mean, self.body_std) if stage == "body" else (self.hand_mean, self.hand_std)
        x = x * std + mean
        if not self.mixes_joints(stage):
            return x
        feet = self.skeleton.feet_in_body.tolist()
        if self.config.model.foot_velocity:
            x = from_foot_velocity(x, feet)
        if self.config.model.window_feet:
            x = from_window_feet(x, self.skeleton.body_root, feet)
        return from_root_relative(x, self.skeleton.body_root)

    def stage_network(self, stage: str) -> StageDenoiser:
        """The denoiser of 'body' or 'hand' (error if the skeleton has no hands)."""
        if stage == "body":
            return self.body
        if stage == "hand" and self.hand is not None:
            return self.hand
        raise ValueError(f"no {stage!r} stage in this model (skeleton {self.skeleton.name!r})")

    def stage_parameters(self, stage: str, part: str = "all") -> list[nn.Parameter]:
        """What one stage trains: its denoiser plus its "no actor" memory ("all"), or only the
        part that reads the actor ("actor": see StageDenoiser.actor_parameters)."""
        extra = [self.null_actor[stage]] if stage in self.null_actor else []
        net = self.stage_network(stage)
        if part == "actor":
            return net.actor_parameters() + extra
        if part != "all":
            raise ValueError(f"stage_parameters: part must be 'all' or 'actor', not {part!r}")
        return list(net.parameters()) + extra

    def null_memory(self, stage: str, batch: int, frames: int) -> torch.Tensor:
        """(B, N*J_a, d) the learned "no actor" memory (error if the model has none)."""
        if stage not in self.null_actor:
            raise ValueError("this model has no 'no actor' memory (model.null_actor is off)")
        from .networks import sinusoidal
        null = self.null_actor[stage]
        pos = sinusoidal(torch.arange(frames, device=null.device), null.shape[-1])
        tokens = null[None, None] + pos[None, :, None]
        return tokens.expand(batch, -1, -1, -1).reshape(batch, frames * null.shape[0], null.shape[-1])

    def actor_memory(self, stage: str, actor_std: torch.Tensor,
                     present: torch.Tensor | None = None) -> torch.Tensor:
        """Encoded actor memory; where present (B,) is 0 the "no actor" memory instead."""
        memory = self.stage_network(stage).encode_actor(actor_std, cache=False).tokens
        if present is None or stage not in self.null_actor:
            return memory
        null = self.null_memory(stage, actor_std.shape[0], actor_std.shape[1])
        return torch.where(present[:, None, None] > 0.5, memory, null)

    def guided_denoise(self, stage: str, x_t: torch.Tensor, t: torch.Tensor, memory,
                       context=None, q_mask=None, k_mask=None, strength: float = 1.0) -> torch.Tensor:
        """Standardized x0 with classifier-free guidance on the actor: u + w (c - u).

        memory: `encode_actor`'s result. Strength 1 (or a model without "no actor") is plain
        conditional denoising; the unconditional pass sees the "no actor" memory and no
        hand-interaction masks. Where `memory` caches its invariants, the "no actor" memory's
        cross-attention keys/values are kept beside them (made once per window, not per step).
        """
        net = self.stage_network(stage)
        cond = net.denoise(x_t, t, memory, context, q_mask, k_mask)
        if strength == 1.0 or stage not in self.null_actor:
            return cond
        b, n = x_t.shape[:2]
        if isinstance(memory, torch.Tensor):
            null = self.null_memory(stage, b, n)
        else:
            null = memory.reuse(f"null actor {b}x{n}", None, lambda: net.memory_from_tokens(
                self.null_memory(stage, b, n), n, memory.cache, memory.precision))
        zero_q = None if q_mask is None else torch.zeros_like(q_mask)
        zero_k = None if k_mask is None else torch.zeros_like(k_mask)
        uncond = net.denoise(x_t, t, null, context, zero_q, zero_k)
        return uncond + strength * (cond - uncond)

    def hand_context(self, reactor_body_std: torch.Tensor) -> torch.Tensor:
        """(B, N, J_B, 3) standardized reactor body -> (B, N, J_B*3) hand-stage condition."""
        return reactor_body_std.flatten(2)

    def hand_masks(self, actor_body: torch.Tensor, reactor_body: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """H-XA query mask (reactor hands) and key mask (actor hands), (B, N, J_H) each."""
        a, r = interaction_masks(actor_body, reactor_body, self.skeleton,
                                 self.config.sampler.contact_threshold)
        return hand_token_masks(r, self.skeleton), hand_token_masks(a, self.skeleton)

    # ---- training ------------------------------------------------------------------------
    def stage_loss(self, stage: str, batch: dict, epoch: int = 0,
                   generator: torch.Generator | None = None,
                   net: nn.Module | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss of one stage on a batch of normalized windows (see module docstring).

        net: a wrapper of the stage network to call instead (DistributedDataParallel).
        """
        net = net or self.stage_network(stage)
        actor_body, reactor_body = batch["actor_body"], batch["reactor_body"]
        b = actor_body.shape[0]
        device = actor_body.device
        present = batch.get("actor_present")
        if stage == "body":
            target, actor = reactor_body, actor_body
            context = q_mask = k_mask = None
        else:
            target, actor = batch["reactor_hands"], batch["actor_hands"]
            context = self.hand_context(self.standardize("body", reactor_body))
            q_mask, k_mask = self.hand_masks(actor_body, reactor_body)
            if present is not None:  # an absent actor has no hands to interact with
                q_mask, k_mask = q_mask * present[:, None, None], k_mask * present[:, None, None]
        x0 = self.standardize(stage, target)
        if self.objective == "regression":
            t = torch.full((b,), self.schedule.num_steps - 1, device=device, dtype=torch.long)
            x_t = torch.zeros_like(x0)
        else:
            t = torch.randint(0, self.schedule.num_steps, (b,), device=device, generator=generator)
            noise = torch.randn(x0.shape, device=device, generator=generator)
            x_t = self.schedule.add_noise(x0, noise, t)
            if stage == "body" and self.config.model.known_frames > 0 and self.training:
                known = draw_known_frames(b, x0.shape[1], self.config.model.known_frames, device, generator)
                x_t = torch.where(known[:, :, None, None], x0, x_t)
        if present is not None and stage in self.null_actor:
            memory = self.actor_memory(stage, self.standardize(stage, actor), present)
            pred_std = self.stage_network(stage).denoise(x_t, t, memory, context, q_mask, k_mask)
        else:
            pred_std = net(x_t, t, self.standardize(stage, actor), context, q_mask, k_mask)
        pred = self.unstandardize(stage, pred_std)
        cfg = self.config.loss
        # model.skip_sigma: x0 - x0_true = c_out (F - F_target), so each window's
        # reconstruction is weighted by 1 / c_out^2 (EDM's lambda) to give the network's own
        # target the same weight at every step
        weight = kin_weight = None
        if self.config.model.skip_sigma > 0 and self.objective != "regression":
            weight = self.stage_network(stage).skip_out[t] ** -2
            kin_weight = weight if cfg.noise_weighted == "squared" else None
        if stage == "body":
            return stage_losses(pred_std, x0, pred, target, actor, cfg, bones=self.bones_body,
                                feet=self.feet, root_motion=batch.get("actor_root"),
                                contact_speed=cfg.foot_contact_speed,
                                use_foot=epoch >= cfg.foot_start_epoch, present=present,
                                recon_weight=weight, kinematic_weight=kin_weight)
        # hands: reaction distances need both hands in the shared body frame
        wr = torch.as_tensor(self.skeleton.hand_wrist_in_body, device=device)
        shift_r, shift_a = reactor_body[:, :, wr], actor_body[:, :, wr]
        return stage_losses(pred_std, x0, pred + shift_r, target + shift_r, actor + shift_a, cfg,
                            bones=self.bones_hand, wrist_rooted=self.hand_wrist_rooted,
                            bone_space=(pred, target), present=present, recon_weight=weight,
                            kinematic_weight=kin_weight)

    def parameter_counts(self) -> dict[str, int]:
        """Trainable parameters per stage."""
        count = lambda m: sum(p.numel() for p in m.parameters() if p.requires_grad) if m else 0
        nulls = {k: v.numel() for k, v in self.null_actor.items()}
        return {"body": count(self.body) + nulls.get("body", 0),
                "hand": count(self.hand) + nulls.get("hand", 0)}


def build_model(config: RemosConfig, skeleton: Skeleton, fps: float, window: int,
                official_specs: dict | None = None) -> nn.Module:
    """The model of `config.model.family`: our `ReMoS`, or the released networks ("official",
    sized by `official_specs` as a converted checkpoint stores them)."""
    if config.model.family == "official":
        from .official.model import OfficialReMoS
        return OfficialReMoS.from_specs(config, skeleton, fps, window, official_specs)
    return ReMoS(config, skeleton, fps, window)
