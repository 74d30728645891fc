"""Training losses (paper Sec. 3.3 and appendix A): reconstruction, reaction, kinematic.

Physical terms are in metres (model space). Tensors are (B, N, J, 3) unless said otherwise.
"""
from __future__ import annotations

import torch

from .config import LossConfig


def window_mean(err: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of per-element errors (B, ...), each window's scaled by weight (B,) when given."""
    if weight is None:
        return err.mean()
    return (weight.reshape(-1, *([1] * (err.dim() - 1))) * err).mean()


def reconstruction_loss(pred: torch.Tensor, target: torch.Tensor,
                        weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_c: mean squared error between predicted and true x0; weight (B,) per window."""
    return window_mean((pred - target) ** 2, weight)


def reaction_loss(pred: torch.Tensor, target: torch.Tensor, actor: torch.Tensor,
                  present: torch.Tensor | None = None) -> torch.Tensor:
    """L_r (eq. 9): exp(-d) weighted |d(x, y) - d(x0, y)| over frames and joints.

    d is the distance between the same joint of reactor and actor in one frame; all three
    tensors must be in one shared space (metres). present (B,): windows with an actor (the
    mean runs over those only; 0 when there is none).
    """
    d_true = torch.linalg.norm(target - actor, dim=-1)
    d_pred = torch.linalg.norm(pred - actor, dim=-1)
    per = (torch.exp(-d_true) * (d_true - d_pred).abs()).flatten(1).mean(1)
    if present is None:
        return per.mean()
    return (per * present).sum() / present.sum().clamp(min=1.0)


def velocity_loss(pred: torch.Tensor, target: torch.Tensor,
                  weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_vel: squared error of frame-to-frame displacements (summed over xyz)."""
    dv = (target[:, 1:] - target[:, :-1]) - (pred[:, 1:] - pred[:, :-1])
    return window_mean((dv ** 2).sum(-1), weight)


def acceleration_loss(pred: torch.Tensor, target: torch.Tensor,
                      weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_acc: squared error of second differences (summed over xyz)."""
    def acc(x):
        return x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
    return window_mean(((acc(target) - acc(pred)) ** 2).sum(-1), weight)


def bone_lengths(x: torch.Tensor, bones: torch.Tensor, wrist_rooted: torch.Tensor | None = None) -> torch.Tensor:
    """(B, N, nbones) lengths of (child, parent) pairs; wrist_rooted adds |x_j| for joints
    whose parent is the (implicit, origin) wrist in wrist-relative hand arrays."""
    parts = []
    if bones.numel():
        parts.append(torch.linalg.norm(x[..., bones[:, 0], :] - x[..., bones[:, 1], :], dim=-1))
    if wrist_rooted is not None and wrist_rooted.numel():
        parts.append(torch.linalg.norm(x[..., wrist_rooted, :], dim=-1))
    return torch.cat(parts, dim=-1) if parts else x.new_zeros(x.shape[:-2] + (0,))


def bone_loss(pred, target, bones, wrist_rooted=None, weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_bone: squared error of bone lengths."""
    lp, lt = bone_lengths(pred, bones, wrist_rooted), bone_lengths(target, bones, wrist_rooted)
    if lp.shape[-1] == 0:
        return pred.new_zeros(())
    return window_mean((lp - lt) ** 2, weight)


def foot_contact(target_world: torch.Tensor, feet: torch.Tensor, speed: float) -> torch.Tensor:
    """(B, N-1, F) contact indicator: the true foot moves less than `speed` m per frame."""
    v = torch.linalg.norm(target_world[:, 1:, feet] - target_world[:, :-1, feet], dim=-1)
    return (v < speed).to(target_world.dtype)


def foot_loss(pred_world: torch.Tensor, contact: torch.Tensor, feet: torch.Tensor,
              weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_foot: squared velocity of the predicted feet on frames with contact."""
    v = pred_world[:, 1:, feet] - pred_world[:, :-1, feet]
    return window_mean((v ** 2).sum(-1) * contact, weight)


def stage_losses(pred_std, target_std, pred, target, actor, cfg: LossConfig, *, bones,
                 wrist_rooted=None, feet=None, root_motion=None, contact_speed=0.01,
                 use_foot=False, bone_space=None, present=None,
                 recon_weight=None, kinematic_weight=None) -> tuple[torch.Tensor, dict[str, float]]:
    """Total weighted loss of one stage and its terms.

    pred_std/target_std: standardized x0 (reconstruction); pred/target/actor: metres in one
    shared space (reaction and kinematic terms). root_motion (B, N, 3): the actor root's
    displacement in the window frame, added back so foot velocities are world velocities.
    bone_space: (pred, target) to measure bone lengths on instead (wrist-relative hands).
    present: (B,) 1 where the window has an actor (the reaction term skips the others).
    recon_weight: (B,) weight of each window's reconstruction term (EDM's lambda(sigma));
    kinematic_weight: (B,) the same for the squared kinematic terms (velocity, acceleration,
    bone, foot). The reaction term (an absolute error) is never weighted.
    """
    bp, bt = bone_space if bone_space is not None else (pred, target)
    kw = kinematic_weight
    terms = {
        "recon": reconstruction_loss(pred_std, target_std, recon_weight),
        "reaction": reaction_loss(pred, target, actor, present),
        "vel": velocity_loss(pred, target, kw),
        "acc": acceleration_loss(pred, target, kw),
        "bone": bone_loss(bp, bt, bones, wrist_rooted, kw),
    }
    kin = cfg.velocity * terms["vel"] + cfg.acceleration * terms["acc"] + cfg.bone * terms["bone"]
    if feet is not None and feet.numel():
        shift = 0 if root_motion is None else root_motion[:, :, None, :]
        contact = foot_contact(target + shift, feet, contact_speed)
        terms["foot"] = foot_loss(pred + shift, contact, feet, kw)
        if use_foot:
            kin = kin + cfg.foot * terms["foot"]
    total = cfg.reconstruction * terms["recon"] + cfg.reaction * terms["reaction"] + cfg.kinematic * kin
    return total, {k: float(v.detach()) for k, v in terms.items()}
