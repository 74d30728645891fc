"""The two stage denoisers of the ReMoS cascade.

Both stages share one shape (`StageDenoiser`): one token per (frame, joint); the actor's
tokens go through a small transformer encoder once per sampling run; each decoder layer is
self-attention over reactor tokens, cross-attention to the actor tokens, a timestep
scale/shift after the attention blocks, then an FFN; a SiLU head predicts x0.

- Body stage: CoST-XA, one (N*J_B) x (N*J_B) cross-attention (paper eq. 6).
- Hand stage: H-XA, queries and keys multiplied by the hand-interaction masks before the
  softmax (eq. 8), plus the stage-one reactor body as a per-frame condition.
All attention goes through `scaled_dot_product_attention` (memory linear in tokens).

Sampling calls `denoise` tens to hundreds of times per window with the same actor. What does
not change across those calls is computed once: `encode_actor` returns an `ActorMemory` that
also carries every decoder layer's cross-attention keys/values, and lazily keeps the frame
embeddings, the hand stage's projected body context and the H-XA masks for
its window; timestep modulations are kept per network (keyed on the weights' versions, so a
training step or a weight load never reuses a stale one). `cache=False` recomputes
everything on every call (the reference the caching is tested against). With
precision='bfloat16' the denoiser runs under autocast on a decoder copy whose Linear weights
are cast once per weight version.
"""
from __future__ import annotations

import copy
import math
from contextlib import nullcontext
from dataclasses import dataclass, field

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


PRECISIONS = ("float32", "bfloat16")


@dataclass
class ActorMemory:
    """An encoded actor window and the per-window invariants every denoising step reuses.

    tokens: (B, N*J_a, d) encoder output. cross_kv: per decoder layer, the linear-projected
    cross-attention keys/values of the normalized tokens (None when caching is off).
    precision: 'float32', or 'bfloat16' to run the network under CPU/GPU autocast.
    """

    tokens: torch.Tensor
    frames: int
    cache: bool = True
    precision: str = "float32"
    cross_kv: list | None = None
    _kept: dict = field(default_factory=dict, repr=False)

    def __getitem__(self, index) -> "ActorMemory":
        """The memory of some batch items (e.g. memory[windows]), their cached keys/values included."""
        kv = None if self.cross_kv is None else [tuple(x[index] for x in layer) for layer in self.cross_kv]
        tokens = self.tokens[index]
        if tokens.dim() == 2:                        # an integer index keeps the batch axis
            tokens, kv = tokens[None], None if kv is None else [tuple(x[None] for x in layer) for layer in kv]
        return ActorMemory(tokens, self.frames, self.cache, self.precision, kv)

    @property
    def nbytes(self) -> int:
        """Bytes held by the encoded tokens and the cached keys/values (as torch.Tensor.nbytes)."""
        kv = [] if self.cross_kv is None else [x for layer in self.cross_kv for x in layer]
        return sum(x.numel() * x.element_size() for x in [self.tokens, *kv])

    def reuse(self, name: str, source, make):
        """make() once per window for the same `source` object (tensor or None), then reuse it.

        A tensor source counts as the same while it is the same object, unchanged in place.
        """
        if not self.cache:
            return make()
        key = (source, getattr(source, "_version", None))
        kept = self._kept.get(name)
        if kept is not None and kept[0][0] is key[0] and kept[0][1] == key[1]:
            return kept[1]
        value = make()
        self._kept[name] = (key, value)
        return value


def _autocast(device: torch.device, precision: str):
    if precision == "float32":
        return nullcontext()
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, not {precision!r}")
    return torch.autocast(device.type, dtype=torch.bfloat16)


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

    def project_memory(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Linear keys and values (B, Nk, d) of the memory (constant across denoising steps)."""
        return self.k(memory), self.v(memory)

    def project(self, query: torch.Tensor, memory: torch.Tensor | None,
                q_scale: torch.Tensor | None = None, k_scale: torch.Tensor | None = None,
                kv: tuple[torch.Tensor, torch.Tensor] | None = None):
        """Per-head q, k, v with the H-XA masks applied to q and k (eq. 8); kv: precomputed."""
        k_lin, v_lin = kv if kv is not None else self.project_memory(memory)
        q, k, v = self._split(self.q(query)), self._split(k_lin), self._split(v_lin)
        if q_scale is not None:   # in q's dtype: a float32 mask would promote bf16 q back to float32
            q = q * q_scale[:, None, :, None].to(q.dtype)
        if k_scale is not None:
            k = k * k_scale[:, None, :, None].to(k.dtype)
        return q, k, v

    def forward(self, query: torch.Tensor, memory: torch.Tensor | None,
                q_scale: torch.Tensor | None = None, k_scale: torch.Tensor | None = None,
                kv: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """Attend from (B, Nq, d) queries over (B, Nk, d) memory (or its precomputed kv)."""
        q, k, v = self.project(query, memory, q_scale, k_scale, kv)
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
    """Per-frame spatial attention, then per-joint temporal attention over a memory.

    Over the actor memory it is the 'w/o CoST-XA' ablation; over the tokens themselves
    (`model.self_attention = "spatial_temporal"`) a factorized self-attention.
    """

    def __init__(self, d_model: int, heads: int, dropout: float):
        super().__init__()
        self.spatial = MultiHeadAttention(d_model, heads, dropout)
        self.temporal = MultiHeadAttention(d_model, heads, dropout)
        self.norm = nn.LayerNorm(d_model)

    def project_memory(self, memory: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Spatial and temporal linear keys/values (B, Nk, d) each, in token order."""
        return self.spatial.project_memory(memory) + self.temporal.project_memory(memory)

    def forward(self, query, memory, frames: int, q_scale=None, k_scale=None, kv=None):
        """query (B, N*Jq, d), memory (B, N*Jk, d) in frame-major token order (or its kv)."""
        b, nq, d = query.shape
        sk_lin, sv_lin, tk_lin, tv_lin = kv if kv is not None else self.project_memory(memory)
        jq, jk = nq // frames, sk_lin.shape[1] // frames
        qs = query.reshape(b * frames, jq, d)
        per_frame = lambda x: x.reshape(b * frames, jk, d)                      # noqa: E731
        per_joint = lambda x: x.reshape(b, frames, jk, d).transpose(1, 2).reshape(b * jk, frames, d)  # noqa: E731
        sq = None if q_scale is None else q_scale.reshape(b * frames, jq)
        sk = None if k_scale is None else k_scale.reshape(b * frames, jk)
        spatial = self.spatial(qs, None, sq, sk, kv=(per_frame(sk_lin), per_frame(sv_lin)))
        spatial = spatial.reshape(b, frames, jq, d)
        # temporal: each reactor joint attends over the same actor joint's frames
        if jq != jk:
            raise ValueError("spatial-temporal cross-attention needs the same joints on both sides")
        tq = self.norm(query.reshape(b, frames, jq, d) + spatial).transpose(1, 2).reshape(b * jq, frames, d)
        temporal = self.temporal(tq, None, kv=(per_joint(tk_lin), per_joint(tv_lin)))
        temporal = temporal.reshape(b, jq, frames, d).transpose(1, 2)
        return (spatial + temporal).reshape(b, nq, d)


def _attend(module: nn.Module, query, memory, frames: int, q_scale=None, k_scale=None, kv=None):
    """Call full or spatial-temporal attention with the arguments each takes."""
    if isinstance(module, SpatialTemporalCrossAttention):
        return module(query, memory, frames, q_scale, k_scale, kv=kv)
    return module(query, memory, q_scale, k_scale, kv=kv)


class DecoderLayer(nn.Module):
    """Self-attention, cross-attention, timestep scale/shift, FFN (pre-norm residuals)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.d_model
        self.norm_self = nn.LayerNorm(d)
        self.self_attn = (MultiHeadAttention(d, cfg.heads, cfg.dropout) if cfg.self_attention == "full"
                          else SpatialTemporalCrossAttention(d, cfg.heads, cfg.dropout))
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

    def memory_kv(self, memory: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """This layer's cross-attention keys/values of the (B, Nk, d) actor memory."""
        return self.cross_attn.project_memory(self.norm_memory(memory))

    def forward(self, x, memory, t_emb, frames: int, q_scale=None, k_scale=None, kv=None,
                time_mod=None):
        """x (B, Nq, d), memory (B, Nk, d) (or kv = memory_kv(memory)), t_emb (B, d).

        time_mod: precomputed (scale, shift) of t_emb for this layer.
        """
        h = self.norm_self(x)
        x = x + self.drop(_attend(self.self_attn, h, h, frames))
        h = self.norm_cross(x)
        kv = kv if kv is not None else self.memory_kv(memory)
        x = x + self.drop(_attend(self.cross_attn, h, None, frames, q_scale, k_scale, kv))
        scale, shift = time_mod if time_mod is not None else self.time(t_emb).chunk(2, dim=-1)
        h = self.norm_ffn(x) * (1 + scale[:, None]) + shift[:, None]
        return x + self.drop(self.ffn(h))


def skip_weights(sigma_data: float, alpha_bar: torch.Tensor | None, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(skip_in, skip_out) per timestep for model.skip_sigma = s (EDM's preconditioning, Karras
    et al. 2022): x0 = c_skip x_t / sqrt(abar) + c_out F with sigma^2 = (1 - abar) / abar,
    c_skip = s^2 / (sigma^2 + s^2), c_out = sigma s / sqrt(sigma^2 + s^2); (0, 1) when s = 0."""
    if sigma_data <= 0:
        return torch.zeros(steps), torch.ones(steps)
    if alpha_bar is None or alpha_bar.shape != (steps,):
        raise ValueError("model.skip_sigma needs the schedule's alpha_bar for every timestep")
    ab = alpha_bar.double()
    sigma2 = (1 - ab) / ab
    c_skip = sigma_data ** 2 / (sigma2 + sigma_data ** 2)
    c_out = sigma2.sqrt() * sigma_data / (sigma2 + sigma_data ** 2).sqrt()
    return (c_skip / ab.sqrt()).float(), c_out.float()


class StageDenoiser(nn.Module):
    """x0-predicting denoiser for one stage of the cascade (body or hands)."""

    def __init__(self, cfg: ModelConfig, joints: int, actor_joints: int, diffusion_steps: int,
                 context_features: int = 0, alpha_bar: torch.Tensor | None = None):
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
        # model.skip_sigma: x0 = skip_in[t] * x_t + skip_out[t] * network (derived from the
        # config and the schedule, so not stored in checkpoints)
        skip_in, skip_out = skip_weights(cfg.skip_sigma, alpha_bar, diffusion_steps)
        self.register_buffer("skip_in", skip_in, persistent=False)
        self.register_buffer("skip_out", skip_out, persistent=False)
        self._time_cache: dict = {}
        self._bf16_layers: tuple | None = None     # (weights key, decoder layers with bf16 Linears)

    def actor_parameters(self) -> list[nn.Parameter]:
        """The parameters that read the actor: its embedding and encoder, and every layer's
        cross-attention (with its norms). The rest (self-attention, FFN, time, head, the
        hands' body context) is the motion prior."""
        parts = [self.actor_in, self.actor_encoder] + [m for layer in self.layers
                                                     for m in (layer.norm_cross, layer.norm_memory, layer.cross_attn)]
        return [self.actor_joint_emb] + [p for m in parts for p in m.parameters()]

    def _frame_features(self, n: int, device: torch.device) -> torch.Tensor:
        """(N, d) sinusoidal frame identity."""
        return sinusoidal(torch.arange(n, device=device), self.d_model)

    def _tokens(self, x: torch.Tensor, proj: nn.Linear, joint_emb: torch.Tensor,
                frames: torch.Tensor) -> torch.Tensor:
        b, n, j, _ = x.shape
        tok = proj(x) + joint_emb[None, None] + frames[None, :, None]
        return tok.reshape(b, n * j, self.d_model)

    def encode_actor(self, actor: torch.Tensor, cache: bool = True,
                     precision: str = "float32") -> ActorMemory:
        """(B, N, J_a, 3) standardized actor -> its memory for every denoising step of a window.

        cache: precompute each decoder layer's cross-attention keys/values now and keep the
        other per-window invariants; False recomputes them on every `denoise` call.
        precision: 'float32' or 'bfloat16' (autocast) for this memory's `denoise` calls.
        """
        if actor.shape[-2] != self.actor_joints:
            raise ValueError(f"actor has {actor.shape[-2]} joints, this stage expects {self.actor_joints}")
        with _autocast(actor.device, precision):
            frames = self._frame_features(actor.shape[1], actor.device)
            tokens = self.actor_encoder(self._tokens(actor, self.actor_in, self.actor_joint_emb, frames))
            kv = [layer.memory_kv(tokens) for layer in self.layers] if cache else None
        return ActorMemory(tokens, actor.shape[1], cache, precision, kv)

    def memory_from_tokens(self, tokens: torch.Tensor, frames: int, cache: bool = True,
                           precision: str = "float32") -> ActorMemory:
        """Wrap (B, N*J_a, d) memory tokens made elsewhere (e.g. a learned 'no actor' memory)."""
        with _autocast(tokens.device, precision):
            kv = [layer.memory_kv(tokens) for layer in self.layers] if cache else None
        return ActorMemory(tokens, frames, cache, precision, kv)

    def _time_modulation(self, t: torch.Tensor) -> list:
        """Per-layer (scale, shift) of the timestep embedding; kept per t at inference."""
        def make():
            t_emb = self.time_mlp(sinusoidal(t, self.d_model))
            return [layer.time(t_emb).chunk(2, dim=-1) for layer in self.layers]
        if self.training or torch.is_grad_enabled():
            return make()
        params = [self.time_mlp[0].weight, self.time_mlp[2].weight] + [layer.time.weight for layer in self.layers]
        key = (tuple(t.tolist()), t.device, torch.is_autocast_enabled(t.device.type), self._weights_key(params))
        if key not in self._time_cache:
            if len(self._time_cache) > 4096:
                self._time_cache.clear()
            self._time_cache[key] = make()
        return self._time_cache[key]

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, memory: "ActorMemory | torch.Tensor",
                context: torch.Tensor | None = None, q_mask: torch.Tensor | None = None,
                k_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Predict x0 (B, N, J, 3) from x_t (B, N, J, 3), steps t (B,), encoded actor memory.

        memory: `encode_actor`'s result (a bare (B, N*J_a, d) tensor is used uncached).
        context: (B, N, C) per-frame condition (hand stage: the reactor body).
        q_mask (B, N, J) and k_mask (B, N, J_a): H-XA multipliers for queries and keys.
        """
        b, n, j, _ = x_t.shape
        if j != self.joints:
            raise ValueError(f"x_t has {j} joints, this stage expects {self.joints}")
        if isinstance(memory, torch.Tensor):
            memory = ActorMemory(memory, n, cache=False)
        if self.context_proj is not None and context is None:
            raise ValueError("this stage needs a context (the stage-one reactor body)")
        with _autocast(x_t.device, memory.precision):
            out = self._denoise(x_t, t, memory, context, q_mask, k_mask)
        out = out.float()
        if self.cfg.skip_sigma > 0:
            out = self.skip_in[t][:, None, None, None] * x_t + self.skip_out[t][:, None, None, None] * out
        return out

    def _weights_key(self, params: list[torch.Tensor]) -> tuple:
        return tuple(p._version for p in params), tuple(p.data_ptr() for p in params)

    def _decoder(self, precision: str) -> nn.ModuleList:
        """The decoder layers to run: under bfloat16 inference a copy whose Linear weights are
        cast once (autocast would cast every weight on every call); LayerNorms stay float32."""
        if precision == "float32" or self.training or torch.is_grad_enabled():
            return self.layers
        key = self._weights_key(list(self.layers.parameters()))
        if self._bf16_layers is None or self._bf16_layers[0] != key:
            layers = copy.deepcopy(self.layers)
            for module in layers.modules():
                if isinstance(module, nn.Linear):
                    module.to(torch.bfloat16)
            self._bf16_layers = (key, layers)
        return self._bf16_layers[1]

    def _denoise(self, x_t, t, memory: ActorMemory, context, q_mask, k_mask) -> torch.Tensor:
        b, n, j, _ = x_t.shape
        frames = memory.reuse("frames", None, lambda: self._frame_features(n, x_t.device))
        h = self._tokens(x_t, self.in_proj, self.joint_emb, frames)
        if self.context_proj is not None:
            h = h + memory.reuse("context", context,
                                 lambda: self.context_proj(context).repeat_interleave(j, dim=1))
        time_mod = self._time_modulation(t) if memory.cache else None
        t_emb = None if memory.cache else self.time_mlp(sinusoidal(t, self.d_model))
        qs = None if q_mask is None else memory.reuse("q_mask", q_mask, lambda: q_mask.reshape(b, n * j).to(h.dtype))
        ks = None if k_mask is None else memory.reuse("k_mask", k_mask, lambda: k_mask.reshape(b, -1).to(h.dtype))
        for i, layer in enumerate(self._decoder(memory.precision)):
            h = layer(h, memory.tokens, t_emb, n, qs, ks,
                      kv=memory.cross_kv[i] if memory.cross_kv is not None else None,
                      time_mod=None if time_mod is None else time_mod[i])
        return self.head(h).reshape(b, n, j, 3)

    def forward(self, x_t, t, actor, context=None, q_mask=None, k_mask=None):
        """Encode the actor and denoise in one call (training)."""
        return self.denoise(x_t, t, self.encode_actor(actor), context, q_mask, k_mask)
