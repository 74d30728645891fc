"""The two stage denoisers of the ReMoS cascade.

Both stages share one shape (`StageDenoiser`): one token per (frame, joint); the actor's
tokens go through a small transformer encoder once per sampling run; each decoder layer is
self-attention over reactor tokens, cross-attention to the actor tokens, a timestep
scale/shift after the attention blocks, then an FFN; a SiLU head predicts x0.

- Body stage: CoST-XA, one (N*J_B) x (N*J_B) cross-attention (paper eq. 6).
- Hand stage: H-XA, queries and keys multiplied by the hand-interaction masks before the
  softmax (eq. 8), plus the stage-one reactor body as a per-frame condition.
All attention goes through `scaled_dot_product_attention` (memory linear in tokens).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig


def sinusoidal(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sinusoidal features of (...,) positions -> (..., dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=positions.device) / half)
    args = positions.float()[..., None] * freqs
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    return F.pad(emb, (0, dim % 2))


class MultiHeadAttention(nn.Module):
    """Multi-head attention over token sequences with optional per-token q/k multipliers."""

    def __init__(self, d_model: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(d_model, d_model)
        self.k = nn.Linear(d_model, d_model)
        self.v = nn.Linear(d_model, d_model)
        self.out = nn.Linear(d_model, d_model)
        self.dropout = dropout

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def project(self, query: torch.Tensor, memory: torch.Tensor,
                q_scale: torch.Tensor | None = None, k_scale: torch.Tensor | None = None):
        """Per-head q, k, v with the H-XA masks applied to q and k (eq. 8)."""
        q, k, v = self._split(self.q(query)), self._split(self.k(memory)), self._split(self.v(memory))
        if q_scale is not None:
            q = q * q_scale[:, None, :, None]
        if k_scale is not None:
            k = k * k_scale[:, None, :, None]
        return q, k, v

    def forward(self, query: torch.Tensor, memory: torch.Tensor,
                q_scale: torch.Tensor | None = None, k_scale: torch.Tensor | None = None) -> torch.Tensor:
        """Attend from (B, Nq, d) queries over (B, Nk, d) memory."""
        q, k, v = self.project(query, memory, q_scale, k_scale)
        drop = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=drop)
        b, h, n, e = y.shape
        return self.out(y.transpose(1, 2).reshape(b, n, h * e))

    def weights(self, query: torch.Tensor, memory: torch.Tensor,
                q_scale: torch.Tensor | None = None, k_scale: torch.Tensor | None = None) -> torch.Tensor:
        """The explicit (B, heads, Nq, Nk) attention matrix (for inspection and tests)."""
        q, k, _ = self.project(query, memory, q_scale, k_scale)
        return torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]), dim=-1)


class SpatialTemporalCrossAttention(nn.Module):
    """The 'w/o CoST-XA' ablation: per-frame spatial cross-attention, then per-joint temporal."""

    def __init__(self, d_model: int, heads: int, dropout: float):
        super().__init__()
        self.spatial = MultiHeadAttention(d_model, heads, dropout)
        self.temporal = MultiHeadAttention(d_model, heads, dropout)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, query, memory, frames: int, q_scale=None, k_scale=None):
        """query (B, N*Jq, d), memory (B, N*Jk, d) in frame-major token order."""
        b, nq, d = query.shape
        jq, jk = nq // frames, memory.shape[1] // frames
        qs = query.reshape(b * frames, jq, d)
        ms = memory.reshape(b * frames, jk, d)
        sq = None if q_scale is None else q_scale.reshape(b * frames, jq)
        sk = None if k_scale is None else k_scale.reshape(b * frames, jk)
        spatial = self.spatial(qs, ms, sq, sk).reshape(b, frames, jq, d)
        # temporal: each reactor joint attends over the same actor joint's frames
        if jq != jk:
            raise ValueError("spatial-temporal cross-attention needs the same joints on both sides")
        tq = self.norm(query.reshape(b, frames, jq, d) + spatial).transpose(1, 2).reshape(b * jq, frames, d)
        tm = memory.reshape(b, frames, jk, d).transpose(1, 2).reshape(b * jk, frames, d)
        temporal = self.temporal(tq, tm).reshape(b, jq, frames, d).transpose(1, 2)
        return (spatial + temporal).reshape(b, nq, d)


class DecoderLayer(nn.Module):
    """Self-attention, cross-attention, timestep scale/shift, FFN (pre-norm residuals)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.d_model
        self.norm_self = nn.LayerNorm(d)
        self.self_attn = MultiHeadAttention(d, cfg.heads, cfg.dropout)
        self.norm_cross = nn.LayerNorm(d)
        self.norm_memory = nn.LayerNorm(d)
        if cfg.cross_attention == "cost":
            self.cross_attn = MultiHeadAttention(d, cfg.heads, cfg.dropout)
        else:
            self.cross_attn = SpatialTemporalCrossAttention(d, cfg.heads, cfg.dropout)
        self.norm_ffn = nn.LayerNorm(d)
        self.time = nn.Linear(d, 2 * d)
        self.ffn = nn.Sequential(nn.Linear(d, cfg.ffn), nn.GELU(), nn.Dropout(cfg.dropout),
                                 nn.Linear(cfg.ffn, d))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x, memory, t_emb, frames: int, q_scale=None, k_scale=None):
        """x (B, Nq, d), memory (B, Nk, d), t_emb (B, d)."""
        h = self.norm_self(x)
        x = x + self.drop(self.self_attn(h, h))
        h, m = self.norm_cross(x), self.norm_memory(memory)
        if isinstance(self.cross_attn, SpatialTemporalCrossAttention):
            x = x + self.drop(self.cross_attn(h, m, frames, q_scale, k_scale))
        else:
            x = x + self.drop(self.cross_attn(h, m, q_scale, k_scale))
        scale, shift = self.time(t_emb).chunk(2, dim=-1)
        h = self.norm_ffn(x) * (1 + scale[:, None]) + shift[:, None]
        return x + self.drop(self.ffn(h))


class StageDenoiser(nn.Module):
    """x0-predicting denoiser for one stage of the cascade (body or hands)."""

    def __init__(self, cfg: ModelConfig, joints: int, actor_joints: int, diffusion_steps: int,
                 context_features: int = 0):
        super().__init__()
        d = cfg.d_model
        self.cfg, self.joints, self.actor_joints = cfg, joints, actor_joints
        self.d_model = d
        self.in_proj = nn.Linear(3, d)
        self.joint_emb = nn.Parameter(torch.randn(joints, d) * 0.02)
        self.actor_in = nn.Linear(3, d)
        self.actor_joint_emb = nn.Parameter(torch.randn(actor_joints, d) * 0.02)
        enc_layer = nn.TransformerEncoderLayer(d, cfg.heads, cfg.ffn, cfg.dropout,
                                               batch_first=True, norm_first=True)
        self.actor_encoder = (nn.TransformerEncoder(enc_layer, cfg.encoder_layers,
                                                    enable_nested_tensor=False)
                              if cfg.encoder_layers > 0 else nn.Identity())
        self.context_proj = nn.Linear(context_features, d) if context_features else None
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.decoder_layers))
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.SiLU(), nn.Linear(d, 3))
        self.diffusion_steps = diffusion_steps

    def _tokens(self, x: torch.Tensor, proj: nn.Linear, joint_emb: torch.Tensor) -> torch.Tensor:
        b, n, j, _ = x.shape
        frames = sinusoidal(torch.arange(n, device=x.device), self.d_model)
        tok = proj(x) + joint_emb[None, None] + frames[None, :, None]
        return tok.reshape(b, n * j, self.d_model)

    def encode_actor(self, actor: torch.Tensor) -> torch.Tensor:
        """(B, N, J_a, 3) standardized actor -> (B, N*J_a, d) memory (cache it across steps)."""
        if actor.shape[-2] != self.actor_joints:
            raise ValueError(f"actor has {actor.shape[-2]} joints, this stage expects {self.actor_joints}")
        return self.actor_encoder(self._tokens(actor, self.actor_in, self.actor_joint_emb))

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, memory: torch.Tensor,
                context: torch.Tensor | None = None, q_mask: torch.Tensor | None = None,
                k_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Predict x0 (B, N, J, 3) from x_t (B, N, J, 3), steps t (B,), encoded actor memory.

        context: (B, N, C) per-frame condition (hand stage: the reactor body).
        q_mask (B, N, J) and k_mask (B, N, J_a): H-XA multipliers for queries and keys.
        """
        b, n, j, _ = x_t.shape
        if j != self.joints:
            raise ValueError(f"x_t has {j} joints, this stage expects {self.joints}")
        h = self._tokens(x_t, self.in_proj, self.joint_emb)
        if self.context_proj is not None:
            if context is None:
                raise ValueError("this stage needs a context (the stage-one reactor body)")
            h = h + self.context_proj(context).repeat_interleave(j, dim=1)
        t_emb = self.time_mlp(sinusoidal(t, self.d_model))
        qs = None if q_mask is None else q_mask.reshape(b, n * j).to(h.dtype)
        ks = None if k_mask is None else k_mask.reshape(b, -1).to(h.dtype)
        for layer in self.layers:
            h = layer(h, memory, t_emb, n, qs, ks)
        return self.head(h).reshape(b, n, j, 3)

    def forward(self, x_t, t, actor, context=None, q_mask=None, k_mask=None):
        """Encode the actor and denoise in one call (training)."""
        return self.denoise(x_t, t, self.encode_actor(actor), context, q_mask, k_mask)
