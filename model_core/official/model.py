"""`OfficialReMoS`: the released body and hand networks behind the interface our sampler drives.

It offers what `ReMoS` offers the sampler (stage networks with `encode_actor`/`denoise`,
standardization, hand masks, schedule, skeleton, fps, window), so pins, in-betweening,
variations, windows and DDIM work on the released weights unchanged. What differs:
- normalization is the release's: actor root per frame, metres, no rotation
  (`canonical_yaw = False`) and no mean/std (standardization is the identity);
- the hand stage gets the release's 4 contact flags, computed from the generated body (the
  authors' test script reads them from ground truth, which generation does not have): a flag
  is on when the two wrists it pairs are closer than `sampler.contact_threshold`;
- the hand network sees right hand then left, our skeleton stores left then right: the
  adapter swaps the halves both ways.
"""
from __future__ import annotations

from dataclasses import asdict

import torch
from torch import nn

from ..config import RemosConfig
from ..diffusion import NoiseSchedule
from ..skeleton import Skeleton
from .diffusion import arm_guidance
from .networks import BODY_JOINTS, HAND_JOINTS, OfficialDenoiser, OfficialNetSpec

# the release's contact-flag columns: (actor side, reactor side) wrist pairs
FLAG_PAIRS = (("right", "right"), ("left", "left"), ("left", "right"), ("right", "left"))


def check_official_skeleton(skeleton: Skeleton) -> None:
    """Raise ValueError unless the skeleton has the release's 27 body and 2 x 11 hand joints."""
    if skeleton.num_body != BODY_JOINTS or len(skeleton.hand_left) != HAND_JOINTS:
        raise ValueError(f"the official networks need the 'remocap' skeleton ({BODY_JOINTS} body joints, "
                         f"{HAND_JOINTS} per hand); got {skeleton.name!r} with {skeleton.num_body} body "
                         f"and {len(skeleton.hand_left)} per hand")


def contact_flags(actor_body: torch.Tensor, reactor_body: torch.Tensor, skeleton: Skeleton,
                  threshold: float) -> torch.Tensor:
    """(B, N, 4) release-order contact flags from wrist-to-wrist distances of two bodies (B, N, 27, 3)."""
    left, right = (int(i) for i in skeleton.wrists_in_body)
    side = {"left": left, "right": right}
    cols = [torch.linalg.vector_norm(actor_body[:, :, side[a]] - reactor_body[:, :, side[r]], dim=-1)
            < threshold for a, r in FLAG_PAIRS]
    return torch.stack(cols, dim=-1).to(actor_body.dtype)


def _swap_hands(x: torch.Tensor) -> torch.Tensor:
    """(..., 22, 3) left-first <-> right-first (the same swap both ways)."""
    return torch.cat([x[..., HAND_JOINTS:, :], x[..., :HAND_JOINTS, :]], dim=-2)


def _float32_only(precision: str) -> None:
    if precision != "float32":
        raise ValueError(f"sampler.precision={precision!r}: the official networks run in float32 only")


class _BodyStage:
    """The body network as the sampler calls a stage network."""

    def __init__(self, net: OfficialDenoiser):
        self.net = net

    def encode_actor(self, actor: torch.Tensor, cache: bool = True, precision: str = "float32") -> torch.Tensor:
        """(B, N, 27, 3) actor body -> encoded actor tokens (no per-window cache; float32 only)."""
        _float32_only(precision)
        return self.net.encode_actor(actor)

    def denoise(self, x_t, t, memory, context=None, q_mask=None, k_mask=None) -> torch.Tensor:
        """x0 prediction (B, N, 27, 3); the body network takes no context or masks."""
        return self.net.decode(x_t, t, memory)[0]


class _HandStage:
    """The hand network as the sampler calls a stage network; q_mask carries the contact flags."""

    def __init__(self, net: OfficialDenoiser):
        self.net = net

    def encode_actor(self, actor: torch.Tensor, cache: bool = True, precision: str = "float32") -> torch.Tensor:
        """(B, N, 22, 3) wrist-relative actor hands, left first -> encoded actor tokens (float32 only)."""
        _float32_only(precision)
        flat = _swap_hands(actor).flatten(2)
        return self.net.encode_actor(torch.cat([flat, flat.new_zeros(flat.shape[:2] + (4,))], dim=-1))

    def denoise(self, x_t, t, memory, context=None, q_mask=None, k_mask=None) -> torch.Tensor:
        """x0 prediction (B, N, 22, 3), left hand first; q_mask: (B, N, 4) contact flags."""
        if q_mask is None:
            raise ValueError("the official hand stage needs the contact flags (model.hand_masks)")
        out = self.net.decode(_swap_hands(x_t).flatten(2), t, memory, q_mask)[0]
        return _swap_hands(out.reshape(x_t.shape))


class OfficialReMoS(nn.Module):
    """The released cascade: `body` and `hand` hold the networks under the release's key names."""

    canonical_yaw = False        # the release normalizes by translation only
    objective = "diffusion"

    def __init__(self, config: RemosConfig, skeleton: Skeleton, fps: float, window: int,
                 body_spec: OfficialNetSpec, hand_spec: OfficialNetSpec):
        super().__init__()
        check_official_skeleton(skeleton)
        if body_spec.kind != "body" or hand_spec.kind != "hand":
            raise ValueError("OfficialReMoS needs a body spec and a hand spec")
        if not window == body_spec.num_frames == hand_spec.num_frames:
            raise ValueError(f"window {window} must equal the networks' frames "
                             f"({body_spec.num_frames} body, {hand_spec.num_frames} hand)")
        self.config, self.skeleton, self.fps, self.window = config, skeleton, float(fps), int(window)
        self.schedule = NoiseSchedule(config.diffusion)
        self.body = OfficialDenoiser(body_spec)
        self.hand = OfficialDenoiser(hand_spec)

    @property
    def official_specs(self) -> dict:
        """Plain-data sizes of both networks (stored in the checkpoint)."""
        return {"body": asdict(self.body.spec), "hand": asdict(self.hand.spec)}

    @classmethod
    def from_specs(cls, config: RemosConfig, skeleton: Skeleton, fps: float, window: int,
                   specs: dict | None) -> "OfficialReMoS":
        """Build from `official_specs` as stored in a checkpoint."""
        if not isinstance(specs, dict) or set(specs) != {"body", "hand"}:
            raise ValueError("an official-family checkpoint must store the sizes of its body and hand networks")
        return cls(config, skeleton, fps, window, OfficialNetSpec(**specs["body"]), OfficialNetSpec(**specs["hand"]))

    def stage_network(self, stage: str):
        """The body or hand network, wrapped for the sampler."""
        if stage == "body":
            return _BodyStage(self.body)
        if stage == "hand":
            return _HandStage(self.hand)
        raise ValueError(f"no {stage!r} stage in the official model")

    def standardize(self, stage: str, x: torch.Tensor) -> torch.Tensor:
        """The release uses no mean/std: identity."""
        return x

    def unstandardize(self, stage: str, x: torch.Tensor) -> torch.Tensor:
        """Identity (see `standardize`)."""
        return x

    def hand_context(self, reactor_body_std: torch.Tensor) -> None:
        """The released hand network takes no body features."""
        return None

    def hand_masks(self, actor_body: torch.Tensor, reactor_body: torch.Tensor) -> tuple[torch.Tensor, None]:
        """(contact flags (B, N, 4) from the generated body, None): the hand stage's q_mask slot."""
        return contact_flags(actor_body, reactor_body, self.skeleton, self.config.sampler.contact_threshold), None

    def guide_sample(self, sample: torch.Tensor, x0: torch.Tensor, actor: torch.Tensor,
                     strength: float) -> torch.Tensor:
        """The release's arm guidance on a body sample after a step, one variation at a time
        (so a variation does not depend on how many run beside it); flags from the x0 estimate."""
        flags = contact_flags(actor, x0, self.skeleton, self.config.sampler.contact_threshold)
        return torch.cat([arm_guidance(sample[k:k + 1], actor[k:k + 1], flags[k:k + 1], strength)
                          for k in range(sample.shape[0])])

    def stage_loss(self, *args, **kwargs):
        """The released networks are inference-only here."""
        raise NotImplementedError("the official family loads the authors' released weights; it cannot be "
                                  "trained with `python -m model_core train` (use our 'paper' config)")

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per stage (8,706,307 each for the release)."""
        return {"body": sum(p.numel() for p in self.body.parameters()),
                "hand": sum(p.numel() for p in self.hand.parameters())}
