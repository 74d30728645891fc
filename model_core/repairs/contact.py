"""Contact guidance: interacting hands pulled together on the x0 estimate, the arm following."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..model import interaction_masks
from ..rig.solve import two_bone_ik
from .base import RunContext, StepFix

HAND_CONTACT_GAP = 0.08  # m: wrist-to-wrist distance of two hands that touch; guidance stops there


def contact_guidance(body: np.ndarray, actor_body: np.ndarray, skeleton, strength: float,
                     threshold: float) -> np.ndarray:
    """Pull each interacting reactor hand toward the actor's nearest interacting hand.

    body (K, N, J_B, 3) world reactor body joints, actor_body (N, J_B, 3). On frames where the
    interaction masks flag a reactor wrist and an actor wrist, the reactor wrist's gap to the
    nearest flagged actor wrist (beyond HAND_CONTACT_GAP) shrinks by `strength`; the arm follows
    by two-bone IK (shoulder fixed, elbow direction and both bone lengths kept).
    """
    actor_k = np.broadcast_to(actor_body, body.shape)
    a_flag, r_flag = (f.numpy() > 0.5 for f in interaction_masks(
        torch.from_numpy(np.array(actor_k)), torch.from_numpy(body), skeleton, threshold))
    wrists = skeleton.wrists_in_body
    rw, aw = body[:, :, wrists], actor_k[:, :, wrists]                        # (K, N, 2, 3)
    dist = np.linalg.norm(rw[:, :, :, None] - aw[:, :, None], axis=-1)       # (K, N, 2r, 2a)
    dist = np.where(a_flag[:, :, None, :], dist, np.inf)
    partner = dist.argmin(axis=-1)
    near = np.take_along_axis(dist, partner[..., None], -1)[..., 0]           # (K, N, 2)
    out = body.copy()
    for side in range(2):
        active = r_flag[:, :, side] & np.isfinite(near[:, :, side]) & (near[:, :, side] > HAND_CONTACT_GAP)
        if not active.any():
            continue
        shoulder, elbow, wrist = skeleton.arms_in_body[side][-3:]
        goal = np.take_along_axis(aw, partner[:, :, side, None, None].repeat(3, -1), 2)[:, :, 0]
        gap = np.where(active, near[:, :, side], HAND_CONTACT_GAP)[..., None]
        pull = strength * (gap - HAND_CONTACT_GAP) / np.maximum(gap, 1e-9)
        target = body[:, :, wrist] + pull * (goal - body[:, :, wrist])
        new_elbow, new_wrist = two_bone_ik(body[:, :, shoulder], body[:, :, elbow], body[:, :, wrist], target)
        sel = active[..., None]
        out[:, :, elbow] = np.where(sel, new_elbow, body[:, :, elbow])
        out[:, :, wrist] = np.where(sel, new_wrist, body[:, :, wrist])
    return out


@dataclass(frozen=True)
class ContactGuidance:
    """`contact_guidance` at `strength` (0-1 of the gap per step) where the interaction masks,
    at `threshold` m, flag both bodies' hands."""

    strength: float
    threshold: float
    name: str = "contact guidance"

    def begin(self, run: RunContext) -> StepFix | None:
        """The pull for one run (None at strength 0)."""
        if self.strength <= 0:
            return None
        actor_body = run.actor[:, run.skeleton.body_indices]
        return lambda world, x0: contact_guidance(world, actor_body, run.skeleton, self.strength, self.threshold)
