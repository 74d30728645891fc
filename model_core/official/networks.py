"""The released body and hand denoisers, rebuilt from SPEC.md §2-§5 under the release's key names.

One class serves both stages (`kind` "body" or "hand"); they share every parameter shape and
differ in their token layout and masks:
- body: 27 tokens per frame, input (B, T, 27, 3); a lower-triangular (token-causal) mask is
  *multiplied* into the self- and cross-attention logits (masked logits become 0, not -inf).
- hand: 22 tokens per frame (right hand 0-10, left 11-21), input (B, T, 66); the actor input is
  (B, T, 70) whose last 4 channels are the contact flags; cross-attention query rows of an
  inactive hand are multiplied by 0; self-attention is unmasked.
Quirks kept on purpose (they are what the weights were trained with): the positional table's
doubled channel index with different sin/cos frequencies over the flattened token index, the
time embedding evaluated in float32 with cos first, no LayerNorm before the FFN, and the
stylization block as each sub-block's only output projection.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

KINDS = ("body", "hand")
BODY_JOINTS = 27
HAND_JOINTS = 11          # per hand
CONTACT_FLAGS = 4


@dataclass(frozen=True)
class OfficialNetSpec:
    """Sizes of one released denoiser (the release: d 256, ff 512, 6 layers, 4 heads, 20 frames)."""

    kind: str
    latent_dim: int = 256
    ff_size: int = 512
    num_layers: int = 6
    num_heads: int = 4
    num_frames: int = 20
    encoder_layers: int = 2
    dropout: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"official network kind must be one of {KINDS}, not {self.kind!r}")
        if self.latent_dim % self.num_heads:
            raise ValueError(f"latent width {self.latent_dim} is not divisible by {self.num_heads} heads")
        for name in ("latent_dim", "ff_size", "num_layers", "num_heads", "num_frames", "encoder_layers"):
            if getattr(self, name) < 1:
                raise ValueError(f"official network {name} must be at least 1, got {getattr(self, name)}")

    @property
    def tokens_per_frame(self) -> int:
        """27 body joints, or 2 x 11 hand joints."""
        return BODY_JOINTS if self.kind == "body" else 2 * HAND_JOINTS

    @property
    def tokens(self) -> int:
        """L: tokens of one window (540 body, 440 hand for the release)."""
        return self.num_frames * self.tokens_per_frame


def positional_table(length: int, dim: int) -> torch.Tensor:
    """The release's positional table (1, length, dim): for even i, sin(p / 1e4^(2i/d)) and
    cos(p / 1e4^(2(i+1)/d)), p the flattened token index; float64 math cast to float32."""
    p = torch.arange(length, dtype=torch.float64)[:, None]
    i = torch.arange(0, dim, 2, dtype=torch.float64)[None]
    table = torch.zeros(length, dim, dtype=torch.float64)
    table[:, 0::2] = torch.sin(p / 10000.0 ** (2.0 * i / dim))
    odd = i[:, : dim // 2]
    table[:, 1::2] = torch.cos(p / 10000.0 ** (2.0 * (odd + 1.0) / dim))
    return table.to(torch.float32)[None]


class PositionalEncoding(nn.Module):
    """Adds the stored table `pe` (a saved buffer) to the first L tokens, then dropout."""

    def __init__(self, dim: int, length: int, dropout: float):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.register_buffer("pe", positional_table(length, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, L, d) + pe[:, :L]."""
        return self.dropout(x + self.pe[:, : x.shape[1]])


class StylizationBlock(nn.Module):
    """Timestep scale/shift: LN(y)(1 + scale) + shift, then SiLU, dropout, Linear."""

    def __init__(self, dim: int, emb_dim: int, dropout: float):
        super().__init__()
        self.emb_layers = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * dim))
        self.norm = nn.LayerNorm(dim)
        self.out_layers = nn.Sequential(nn.SiLU(), nn.Dropout(dropout), nn.Linear(dim, dim))

    def forward(self, y: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """y (B, L, d), emb (B, e) -> (B, L, d)."""
        scale, shift = self.emb_layers(emb)[:, None, :].chunk(2, dim=2)
        return self.out_layers(self.norm(y) * (1 + scale) + shift)


def _attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int,
            mask: torch.Tensor | None, dropout: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """Heads as contiguous channel blocks; logits scaled, then multiplied by mask (B|1, N|1, M|1).

    Computed head-major (B, H, N, M) so the softmax runs over contiguous memory; the logits
    are returned as the release lays them out, (B, N, M, H).
    """
    b, n, d = q.shape
    m = k.shape[1]
    hd = d // heads
    split = lambda x, length: x.view(b, length, heads, hd).transpose(1, 2)
    logits = (split(q, n) @ split(k, m).transpose(-1, -2)).div_(math.sqrt(hd))
    if mask is not None:
        logits.mul_(mask[:, None])
    weights = dropout(torch.softmax(logits, dim=-1))
    out = (weights @ split(v, m)).transpose(1, 2).reshape(b, n, d)
    return out, logits.permute(0, 2, 3, 1)


class SelfAttentionBlock(nn.Module):
    """q, k, v from norm(h); output through the stylization block."""

    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.query, self.key, self.value = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.proj_out = StylizationBlock(dim, dim, dropout)

    def forward(self, h, emb, mask):
        """(residual update, masked pre-softmax logits)."""
        x = self.norm(h)
        y, logits = _attend(self.query(x), self.key(x), self.value(x), self.heads, mask, self.dropout)
        return self.proj_out(y, emb), logits


class CrossAttentionBlock(nn.Module):
    """q from norm(h), k and v from mot1_norm(actor tokens); output through the stylization block."""

    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.mot1_norm = nn.LayerNorm(dim)
        self.query, self.key, self.value = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.proj_out = StylizationBlock(dim, dim, dropout)

    def forward(self, h, actor, emb, mask):
        """(residual update, masked pre-softmax logits)."""
        x, a = self.norm(h), self.mot1_norm(actor)
        y, logits = _attend(self.query(x), self.key(a), self.value(a), self.heads, mask, self.dropout)
        return self.proj_out(y, emb), logits


class FeedForwardBlock(nn.Module):
    """linear2(GELU(linear1(h))) with no LayerNorm in front, then the stylization block."""

    def __init__(self, dim: int, ff: int, dropout: float):
        super().__init__()
        self.linear1 = nn.Linear(dim, ff)
        self.linear2 = nn.Linear(ff, dim)
        self.activation = nn.GELU()
        self.dropout = nn.Dropout(dropout)
        self.proj_out = StylizationBlock(dim, dim, dropout)

    def forward(self, h, emb):
        """Residual update (B, L, d)."""
        return self.proj_out(self.linear2(self.dropout(self.activation(self.linear1(h)))), emb)


class DecoderBlock(nn.Module):
    """Self-attention, cross-attention, FFN; each added to the residual stream."""

    def __init__(self, dim: int, ff: int, heads: int, dropout: float):
        super().__init__()
        self.sa_block = SelfAttentionBlock(dim, heads, dropout)
        self.ca_block = CrossAttentionBlock(dim, heads, dropout)
        self.ffn = FeedForwardBlock(dim, ff, dropout)

    def forward(self, h, actor, emb, sa_mask, ca_mask):
        """(h, self-attention logits, cross-attention logits)."""
        update, s_logits = self.sa_block(h, emb, sa_mask)
        h = h + update
        update, c_logits = self.ca_block(h, actor, emb, ca_mask)
        h = h + update
        return h + self.ffn(h, emb), s_logits, c_logits


class OfficialDenoiser(nn.Module):
    """One released denoiser; `load_state_dict` takes the release's state dict as it is."""

    def __init__(self, spec: OfficialNetSpec):
        super().__init__()
        self.spec = spec
        d, L = spec.latent_dim, spec.tokens
        self.motion1_pre_proj = nn.Linear(3, d)
        self.m1_temporal_pos_encoder = PositionalEncoding(d, L, spec.dropout)
        layer = nn.TransformerEncoderLayer(d, spec.num_heads, dim_feedforward=spec.ff_size,
                                           dropout=spec.dropout, activation="gelu", batch_first=True)
        self.mot1TransEncoder = nn.TransformerEncoder(layer, num_layers=spec.encoder_layers,
                                                      enable_nested_tensor=False)
        self.mot1_ln = nn.LayerNorm(d)
        self.time_embed = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.motion2_pre_proj = nn.Linear(3, d)
        self.m2_temporal_pos_encoder = PositionalEncoding(d, L, spec.dropout)
        self.temporal_decoder_blocks = nn.ModuleList(
            DecoderBlock(d, spec.ff_size, spec.num_heads, spec.dropout) for _ in range(spec.num_layers))
        self.out = nn.Linear(d, 3)
        half = d // 2
        # float32 frequencies, not saved; .double() widens them exactly (the f64 reference does too).
        # The release takes a float32 exp, whose last bit depends on the CPU's vector kernel (one
        # of 32 differs on an AMD EPYC from the Xeon the test vectors came from: 5e-10 in the f64
        # output); a float64 exp rounded to float32 is the correctly rounded value everywhere.
        arg = -math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half
        self.register_buffer("freqs", torch.exp(arg.double()).float(), persistent=False)

    # ---- pieces ------------------------------------------------------------------------------
    def time_embedding(self, t: torch.Tensor) -> torch.Tensor:
        """(B,) int steps -> (B, d): MLP of [cos(t f), sin(t f)], t cast to the frequencies' dtype."""
        args = t.to(self.freqs.dtype)[:, None] * self.freqs[None]
        e = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
        if self.spec.latent_dim % 2:
            e = torch.cat([e, torch.zeros_like(e[:, :1])], dim=-1)
        return self.time_embed(e.to(self.out.weight.dtype))

    def _tokens(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, ...) joint coordinates -> (B, T * tokens_per_frame, 3), frame-major."""
        b, frames = x.shape[:2]
        if self.spec.kind == "hand":
            x = x[..., : 2 * HAND_JOINTS * 3]
        return x.reshape(b, frames * self.spec.tokens_per_frame, 3)

    def encode_actor(self, motion1: torch.Tensor) -> torch.Tensor:
        """Actor (body (B, T, 27, 3); hand (B, T, 70)) -> encoded tokens (B, L, d) after mot1_ln."""
        self._check(motion1, "actor")
        x = self.m1_temporal_pos_encoder(self.motion1_pre_proj(self._tokens(motion1)))
        return self.mot1_ln(self.mot1TransEncoder(x))

    def masks(self, frames: int, flags: torch.Tensor | None = None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(self-attention mask, cross-attention mask), each broadcastable to (B, L, L).

        flags: the hand network's (B, T, 4) contact flags (unused by the body network).
        """
        dtype, device = self.out.weight.dtype, self.out.weight.device
        if self.spec.kind == "body":
            L = frames * self.spec.tokens_per_frame
            causal = 1 - torch.triu(torch.ones(L, L, dtype=dtype, device=device), 1)
            return causal[None], causal[None]
        if flags is None or flags.shape[1:] != (frames, CONTACT_FLAGS):
            raise ValueError(f"the official hand network needs (B, {frames}, {CONTACT_FLAGS}) contact flags")
        return None, hand_row_mask(flags).to(dtype)[:, :, None]

    def decode(self, x_t: torch.Tensor, t: torch.Tensor, actor_tokens: torch.Tensor,
               flags: torch.Tensor | None = None, stop_after: int | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x0 prediction shaped like x_t, last block's self logits, cross logits).

        flags: (B, T, 4) contact flags (hand network only). stop_after: return the hidden
        state (B, L, d) after that decoder block instead of x0.
        """
        self._check(x_t, "x_t")
        emb = self.time_embedding(t)
        sa_mask, ca_mask = self.masks(x_t.shape[1], flags)
        h = self.m2_temporal_pos_encoder(self.motion2_pre_proj(self._tokens(x_t)))
        s_logits = c_logits = None
        for i, block in enumerate(self.temporal_decoder_blocks):
            h, s_logits, c_logits = block(h, actor_tokens, emb, sa_mask, ca_mask)
            if stop_after == i:
                return h, s_logits, c_logits
        return self.out(h).reshape(x_t.shape), s_logits, c_logits

    def forward(self, motion2: torch.Tensor, timesteps: torch.Tensor, motion1: torch.Tensor):
        """The release's forward: (x0_hat, s_attn, c_attn), logits shaped (B, L, L, H)."""
        flags = motion1[..., 2 * HAND_JOINTS * 3:] if self.spec.kind == "hand" else None
        return self.decode(motion2, timesteps, self.encode_actor(motion1), flags)

    def _check(self, x: torch.Tensor, what: str) -> None:
        spec = self.spec
        if self.spec.kind == "body":
            ok = x.dim() == 4 and x.shape[2:] == (BODY_JOINTS, 3)
            want = f"(B, T, {BODY_JOINTS}, 3)"
        else:
            feats = 2 * HAND_JOINTS * 3 + (CONTACT_FLAGS if what == "actor" else 0)
            ok = x.dim() == 3 and x.shape[2] == feats
            want = f"(B, T, {feats})"
        if not ok or not 1 <= x.shape[1] <= spec.num_frames:
            raise ValueError(f"official {spec.kind} network: {what} must be {want} with T <= "
                             f"{spec.num_frames}; got {tuple(x.shape)}")


def hand_row_mask(flags: torch.Tensor) -> torch.Tensor:
    """(B, T, 4) contact flags -> (B, T * 22) query-row mask, as the release indexes them:
    right-hand tokens 0-10 active where flag 0 or 1 equals 1, left tokens 11-21 where 2 or 3 do."""
    right = (flags[..., 0] == 1) | (flags[..., 1] == 1)
    left = (flags[..., 2] == 1) | (flags[..., 3] == 1)
    rows = torch.cat([right[..., None].expand(*right.shape, HAND_JOINTS),
                      left[..., None].expand(*left.shape, HAND_JOINTS)], dim=-1)
    return rows.flatten(1)
