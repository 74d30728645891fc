"""Cascaded sampling: body (with guidance) -> interaction masks -> hands. The denoising loop only.

`ReactionSampler.run` returns a `SamplingRun`: iterate it to advance the denoising (it yields
`Progress`), stop iterating to cancel, read `.result` when it is exhausted.

Clips longer than the model's window are cut into overlapping windows that are denoised
together (MultiDiffusion-style): at every step each window's x0 estimate is taken to world
space (every window has its own normalization frame), the estimates are cross-faded on the
overlaps into one clip, and every window continues from that shared estimate, so the windows
agree while they are denoised and no seam is left. The network runs on at most `window_batch`
windows at a time, which bounds memory on long clips. With `sampler.long_clips = "continue"`
the windows are sampled one after another instead, each keyed on the frames it shares with the
clip so far (`continue_context`); a model trained with known frames (`model.known_frames`)
takes those frames, and any full-pose key, into its input clean instead of forward-noised.

The loop applies the model's own guidance (spatial guidance on x0, Eq. 11, or the released
networks' guidance on the sample; classifier-free guidance on the actor) and, at every body
step, hands the shared world estimate to the repairs it was given (`model_core.repairs`: named
steps such as the root pace or the reach to pins, attached by the pipeline), in order. Then both
stages apply the constraints: pins and keys (world model space) replace their entries and their
residual eases into the neighbouring frames, so the free frames are denoised in agreement with
them (a cheap form of reconstruction guidance); x_t gets the forward-noised targets (appendix
A.4). Pins and keys are met exactly.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from typing import Iterator, Sequence

import numpy as np
import torch

from .config import SamplerConfig
from .devices import native_bfloat16, resolve_device
from .diffusion import make_scheduler
from .model import ReMoS, interaction_masks
from .networks import ActorMemory
from .normalization import check_positions, to_model, window_frame
from .repairs.base import Repair, RunContext
from .rig.solve import ease_to_targets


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

    def __init__(self, model: ReMoS, config: SamplerConfig | None = None, device: str = "auto",
                 repairs: Sequence[Repair] = ()):
        self.config = config or model.config.sampler
        self.repairs = tuple(repairs)   # run in order on the body estimate at every step
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        if self.config.guidance_kind == "official" and not hasattr(model, "guide_sample"):
            raise ValueError("sampler.guidance_kind 'official' needs a model of the official family")
        if self.config.precision == "bfloat16" and not native_bfloat16(self.device):
            # measured on an AVX2 CPU: the `cpu` config 2.6x, the `paper` config 4.6x slower than float32
            warnings.warn(f"sampler.precision = 'bfloat16' on a {self.device.type.upper()} without bfloat16 "
                          "units: sampling runs several times slower than float32; set precision = 'float32'",
                          RuntimeWarning, stacklevel=2)
        # At least two thirds of the window: where two windows' motions differ, the cross-fade is
        # the transition, and a short overlap squeezes it into a visible jump (on the starter, an
        # overlap of 8 of 24 frames leaves 0.13 m/frame root steps, 16 leaves 0.05).
        self.overlap = min(max(self.config.window_overlap, 2 * model.window // 3), model.window - 1)
        if self.config.long_clips == "continue" and self.config.continue_context >= model.window:
            raise ValueError(f"sampler.continue_context = {self.config.continue_context} frames leaves "
                             f"nothing new in the model's {model.window}-frame windows; use fewer")

    def steps_per_stage(self) -> int:
        """Denoising steps each stage runs per window."""
        if self.model.objective == "regression":
            return 1
        return self.model.schedule.num_steps if self.config.method == "ddpm" else self.config.steps

    def run(self, actor_world: np.ndarray, constraints: Constraints | None = None,
            variations: int = 1, seed: int = 0) -> "SamplingRun | ContinuedRun":
        """Prepare a run for an actor clip (N, J, 3) at the model's fps (nothing runs yet): its
        windows fused, or one after another (`sampler.long_clips = "continue"`)."""
        skel = self.model.skeleton
        actor_world = np.asarray(actor_world, dtype=np.float64)
        check_positions(actor_world, skel, "actor")
        if constraints is not None:
            constraints.validate(actor_world.shape[0], skel.num_joints)
        if not isinstance(variations, (int, np.integer)) or variations < 1:
            raise ValueError(f"variations must be a positive integer, got {variations!r}")
        if self.config.long_clips == "continue" and actor_world.shape[0] > self.model.window:
            # Not with pins: the body walks over to a pinned wrist in the frames before the pin,
            # which a continuing window has already fixed (the forearm would stretch to reach it)
            if constraints is None or not (constraints.mask.any(-1) & ~constraints.mask.all(-1)).any():
                return ContinuedRun(self, actor_world, constraints, int(variations), int(seed))
            warnings.warn("sampler.long_clips = 'continue' does not take pins: this clip's windows are "
                          "fused (all denoised together) so the body can walk over to the pinned joints "
                          "in time", RuntimeWarning, stacklevel=2)
        return SamplingRun(self, actor_world, constraints, int(variations), int(seed))


def _pad_end(clip: np.ndarray, frames: int) -> np.ndarray:
    """`frames` frames to follow the clip: it played backward from its end (no stop, no jump)."""
    if frames <= 0:
        return clip[:0]
    reflected = clip[-2::-1][:frames] if len(clip) > 1 else clip[-1:]
    return np.concatenate([reflected, np.repeat(reflected[-1:], frames - len(reflected), 0)])


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class ClipWindows:
    """The windows of one clip: actor in each window's frame, and the maps to/from world space.

    Each window has its own normalization (actor root per frame, yaw of its first frame), so
    estimates are compared and averaged in world space. Cross-fade weights rise and fall
    smoothly over each overlap and are normalized, so every frame is a convex combination.
    """

    def __init__(self, actor: np.ndarray, skeleton, window: int, overlap: int, canonical_yaw: bool = True,
                 origin: str = "per_frame"):
        self.frames, self.size = actor.shape[0], window
        self.starts = window_starts(self.frames, window, overlap)
        self.lengths = [min(window, self.frames - s) for s in self.starts]
        bodies, hands, rots, origins = [], [], [], []
        for s0, length in zip(self.starts, self.lengths):
            a = actor[s0:s0 + length]
            if length < window:  # short clip: hold the last actor pose; the padding is cropped
                a = np.concatenate([a, np.repeat(a[-1:], window - length, axis=0)])
            frame = window_frame(a, skeleton, origin)   # origin: the model's data.origin
            if not canonical_yaw:  # e.g. the released networks: translation only
                frame = replace(frame, yaw=0.0)
            b, h = to_model(a, frame, skeleton)
            bodies.append(b), hands.append(h), rots.append(frame.rotation), origins.append(frame.origin)
        self.actor_body, self.actor_hands = np.stack(bodies), np.stack(hands)
        self.rotation, self.origin = np.stack(rots), np.stack(origins)
        self.weight = self._weights()

    def __len__(self) -> int:
        return len(self.starts)

    def _weights(self) -> np.ndarray:
        count, size = len(self.starts), self.size
        local = np.arange(size) + 0.5
        weight = np.ones((count, size))
        for i, s0 in enumerate(self.starts):
            if i > 0 and (lead := self.starts[i - 1] + size - s0) > 0:
                weight[i] *= _smoothstep(local / lead)
            if i + 1 < count and (trail := s0 + size - self.starts[i + 1]) > 0:
                weight[i] *= _smoothstep((size - local) / trail)
        return weight

    def fuse(self, x: np.ndarray, relative: bool = False) -> np.ndarray:
        """Per-window model-space estimates (K, Wn, W, J, 3) -> one world clip (K, N, J, 3).

        relative: hand joints (wrist-relative), which are only rotated."""
        out = np.zeros((x.shape[0], self.frames) + x.shape[3:])
        total = np.zeros(self.frames)
        for i, (s0, length) in enumerate(zip(self.starts, self.lengths)):
            world = x[:, i, :length] @ self.rotation[i]
            if not relative:
                world = world + self.origin[i, :length, None]
            w = self.weight[i, :length]
            out[:, s0:s0 + length] += w[None, :, None, None] * world
            total[s0:s0 + length] += w
        out /= total[None, :, None, None]
        return out

    def split(self, world: np.ndarray, own: np.ndarray, relative: bool = False) -> np.ndarray:
        """A world clip (K, N, J, 3) -> each window's model space (K, Wn, W, J, 3); padding keeps `own`."""
        out = np.array(own, dtype=np.float64, copy=True)
        for i, (s0, length) in enumerate(zip(self.starts, self.lengths)):
            seg = world[:, s0:s0 + length]
            if not relative:
                seg = seg - self.origin[i, :length, None]
            out[:, i, :length] = seg @ self.rotation[i].T
        return out

    def split_mask(self, mask: np.ndarray) -> np.ndarray:
        """(N, J) clip mask -> (Wn, W, J) window masks (padding unconstrained)."""
        out = np.zeros((len(self.starts), self.size, mask.shape[1]), dtype=bool)
        for i, (s0, length) in enumerate(zip(self.starts, self.lengths)):
            out[i, :length] = mask[s0:s0 + length]
        return out


# a key's correction eases over at most this times `constraint_falloff` (`key_ease_speed`)
KEY_EASE_LONGEST = 4
CONTINUE_SEED_STRIDE = 100_003   # seed offset between windows sampled in order
ACTOR_CACHE_BYTES = 512 * 2 ** 20   # encoded actor windows kept for all steps up to this size


class BatchMemories:
    """The encoded actor of each network batch of a stage: encoded when first needed and kept
    for every later step, as long as all of them fit ACTOR_CACHE_BYTES (past that, a long
    clip's batches are encoded again at every step, which bounds memory)."""

    def __init__(self, encode, actor: torch.Tensor, chunks: list[torch.Tensor], windows: int):
        self.encode, self.actor, self.windows = encode, actor, windows
        self.items = sum(len(c) for c in chunks)
        self.kept: list[ActorMemory | torch.Tensor | None] = [None] * len(chunks)
        self.keep: bool | None = None             # decided from the first batch's size

    def __call__(self, batch: int, items: torch.Tensor) -> ActorMemory | torch.Tensor:
        """The memory of network batch `batch` (its items are variation-major window indices)."""
        if self.kept[batch] is not None:
            return self.kept[batch]
        memory = self.encode(self.actor[items % self.windows])
        if self.keep is None:
            # an ActorMemory, or the official networks' bare token tensor: both have nbytes
            self.keep = memory.nbytes / len(items) * self.items <= ACTOR_CACHE_BYTES
        if self.keep:
            self.kept[batch] = memory
        return memory


class _Steps:
    """A run's iteration: iterate for Progress, close() to cancel, then read `.result` (K, N, J, 3)."""

    result: np.ndarray | None
    _iter: Iterator[Progress]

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


class SamplingRun(_Steps):
    """One sampling of a clip's windows denoised together (fused), or of one continued window."""

    continuing = False

    def __init__(self, sampler: ReactionSampler, actor: np.ndarray, constraints: Constraints | None,
                 variations: int, seed: int, continues: int | None = None, clip_actor: np.ndarray | None = None):
        self.sampler, self.actor, self.constraints = sampler, actor, constraints
        # a window of a continued clip (`ContinuedRun`): the leading frames it continues (0: the first)
        self.continues = continues
        # the whole clip's actor (a continued window's actor is one window of it), for the repairs
        self.clip_actor = actor if clip_actor is None else clip_actor
        self.variations, self.seed = variations, seed
        model = sampler.model
        # A window's first and last frames come out worst (the clip's ends have no neighbour to
        # fade with): the actor is played backward for `pad` frames beyond each end, then cropped
        # (a clip that fits one window is padded only as far as that window reaches).
        N, W = actor.shape[0], model.window
        self.pad = W // 4 if N > W else min(W // 4, (W - N) // 2)
        self.padded = np.concatenate([_pad_end(actor[::-1], self.pad)[::-1], actor, _pad_end(actor, self.pad)])
        self.windows = ClipWindows(self.padded, model.skeleton, model.window, sampler.overlap,
                                   getattr(model, "canonical_yaw", True), model.config.data.origin)
        self.starts = self.windows.starts
        stages = 2 if model.hand is not None else 1
        self.total = len(self.starts) * stages * sampler.steps_per_stage()
        self.result: np.ndarray | None = None
        self._counter = 0
        self._iter = self._generate()

    # ---- internals -----------------------------------------------------------------------
    def _padded_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        """(mask (N, J), targets (N, J, 3)) of the pins/keys on the padded clip's frames."""
        n, joints = len(self.padded), self.padded.shape[1]
        mask, targets = np.zeros((n, joints), dtype=bool), np.zeros((n, joints, 3))
        if self.constraints is not None:
            frames = slice(self.pad, self.pad + len(self.actor))
            mask[frames], targets[frames] = self.constraints.mask, self.constraints.positions
        return mask, targets

    def _begin_repairs(self, mask: np.ndarray, targets: np.ndarray) -> list:
        """The step functions of the sampler's repairs for this run (those with work in it)."""
        model = self.sampler.model
        run = RunContext(model.skeleton, float(model.fps), self.padded, mask, targets,
                         self.sampler.config.constraint_falloff, self.continues, self.clip_actor, self.windows)
        return [fix for fix in (repair.begin(run) for repair in self.sampler.repairs) if fix is not None]

    def _generators(self) -> list[torch.Generator]:
        dev = self.sampler.device
        return [torch.Generator(device=dev).manual_seed(self.seed + k) for k in range(self.variations)]

    def _randn(self, gens, shape) -> torch.Tensor:
        dev = self.sampler.device
        return torch.stack([torch.randn(shape, generator=g, device=dev) for g in gens])

    def _clip_noise(self, gens, joints: int) -> torch.Tensor:
        """Initial noise drawn per clip frame, so overlapping windows start from the same noise."""
        ws = self.windows
        clip = self._randn(gens, (max(ws.frames, ws.size), joints, 3))
        return torch.stack([clip[:, s0:s0 + ws.size] for s0 in ws.starts], dim=1)

    def _generate(self) -> Iterator[Progress]:
        model, cfg = self.sampler.model, self.sampler.config
        skel, K, ws = model.skeleton, self.variations, self.windows
        N, dev, pad = ws.frames, self.sampler.device, self.pad
        gens = self._generators()
        mask, targets = self._padded_constraints()
        bi, hi = skel.body_indices, skel.hand_indices
        repairs = self._begin_repairs(mask, targets)
        ease_step = cfg.key_ease_speed / float(model.fps)   # m/frame a key's correction eases in at most

        def body_fix(world: np.ndarray, x0: np.ndarray) -> np.ndarray:
            for repair in repairs:
                world = repair(world, x0)
            if mask[:, bi].any():   # constraint inpainting: every pin and key met, its residual eased
                world = ease_to_targets(world, mask[:, bi], targets[:, bi], cfg.constraint_falloff,
                                        ease_step, KEY_EASE_LONGEST * cfg.constraint_falloff)
            return world

        a_body = torch.as_tensor(ws.actor_body, device=dev)
        body_world, body_win = yield from self._denoise_stage(
            "body", a_body, None, None, None, body_fix, ws.split_mask(mask[:, bi]),
            ws.split(np.broadcast_to(targets[:, bi], (K, N, len(bi), 3)), np.zeros((K, len(ws), ws.size, len(bi), 3))),
            gens, relative=False, guide=cfg.guidance > 0)
        out = np.zeros((K, N, skel.num_joints, 3))
        out[:, :, bi] = body_world
        if model.hand is not None:
            wrists = body_world[:, :, skel.hand_wrist_in_body]                     # (K, N, J_H, 3)
            rel_targets = targets[None, :, hi] - wrists

            def hand_fix(world: np.ndarray, x0: np.ndarray) -> np.ndarray:
                if mask[:, hi].any():
                    world = ease_to_targets(world, mask[:, hi], rel_targets, cfg.constraint_falloff,
                                            ease_step, KEY_EASE_LONGEST * cfg.constraint_falloff)
                return world

            body_t = torch.as_tensor(body_win, dtype=torch.float32, device=dev).flatten(0, 1)
            a_body_k = a_body[None].expand(K, -1, -1, -1, -1).flatten(0, 1)
            q_mask, k_mask = model.hand_masks(a_body_k, body_t)
            context = model.hand_context(model.standardize("body", body_t))
            hands_world, _ = yield from self._denoise_stage(
                "hand", torch.as_tensor(ws.actor_hands, device=dev), context, q_mask, k_mask, hand_fix,
                ws.split_mask(mask[:, hi]),
                ws.split(rel_targets, np.zeros((K, len(ws), ws.size, len(hi), 3)), relative=True),
                gens, relative=True, guide=False)
            out[:, :, hi] = hands_world + wrists
        self.result = out[:, pad:N - pad].astype(np.float32)

    @torch.no_grad()
    def _denoise_stage(self, stage, actor, context, q_mask, k_mask, fix, mask_win, targets_win, gens, *,
                       relative: bool, guide: bool):
        """Denoise all windows of one stage together; returns (world clip, final window estimates)."""
        model, cfg, ws = self.sampler.model, self.sampler.config, self.windows
        net = model.stage_network(stage)
        dev, K, Wn = actor.device, self.variations, len(ws)
        joints = targets_win.shape[-2]
        shape = (Wn, ws.size, joints, 3)                      # per variation
        # network batches run window-major (all variations of a window together), so Progress
        # can report each window as it is done
        order = torch.as_tensor([k * Wn + w for w in range(Wn) for k in range(K)], device=dev)
        chunks = order.split(cfg.window_batch)
        actor_std = model.standardize(stage, actor)
        encode = lambda a: net.encode_actor(a, cache=cfg.cache, precision=cfg.precision)
        memory_of = BatchMemories(encode, actor_std, chunks, Wn)
        mask_t = torch.as_tensor(mask_win, device=dev)[None, ..., None]
        has_mask = bool(mask_win.any())
        targets_m = torch.as_tensor(targets_win, dtype=torch.float32, device=dev)
        # where a network coordinate mixes joints (a root-relative body), a pinned joint's
        # coordinate depends on the current root estimate: recomposed after every prediction
        mixes = getattr(model, "mixes_joints", lambda _: False)(stage)
        targets_std = None if mixes else model.standardize(stage, targets_m)
        # frames known whole enter clean where the network was trained so (model.known_frames);
        # a root-relative body's targets are composed with the estimate, so from the first step on
        clean = stage == "body" and model.config.model.known_frames > 0
        clean_t = torch.as_tensor(mask_win.all(-1), device=dev)[None, ..., None, None] if clean else None
        actor_m = actor[None].expand(K, -1, -1, -1, -1)

        def predict(x_t, t):
            flat = x_t.flatten(0, 1)
            x0 = torch.empty_like(flat)
            for i, items in enumerate(chunks):
                w = items % Wn
                memory = memory_of(i, items)
                tt = torch.full((len(items),), t, device=dev, dtype=torch.long)
                args = (flat[items], tt, memory, None if context is None else context[items],
                        None if q_mask is None else q_mask[items], None if k_mask is None else k_mask[items])
                # classifier-free guidance on the actor for models with a "no actor" memory
                x0[items] = (model.guided_denoise(stage, *args, strength=cfg.stage_reaction_strength(stage))
                             if hasattr(model, "guided_denoise") else net.denoise(*args))
                for done in w[items // Wn == K - 1].tolist():
                    self._counter += 1
                    yield Progress(stage, self._counter, self.total, done, Wn)
            x0 = model.unstandardize(stage, x0)
            if guide and cfg.guidance_kind == "remos":
                x0 = spatial_guidance(x0, actor_m.flatten(0, 1), model.skeleton, cfg.guidance, cfg.contact_threshold)
            x0 = x0.reshape(x_t.shape).cpu().numpy().astype(np.float64)
            world = fix(ws.fuse(x0, relative), x0)
            fused = ws.split(world, x0, relative)
            return world, fused

        if model.objective == "regression":
            t = model.schedule.num_steps - 1
            world, fused = yield from predict(torch.zeros((K,) + shape, device=dev), t)
            return world, fused
        sched = make_scheduler(cfg.method, model.schedule, cfg.steps, cfg.eta)
        x_t = self._clip_noise(gens, joints)
        if has_mask and targets_std is not None:
            noised = sched.add_noise(targets_std, self._randn(gens, shape), sched.timesteps[0])
            x_t = torch.where(mask_t, noised, x_t)
            if clean_t is not None:
                x_t = torch.where(clean_t, targets_std, x_t)
        world = fused = None
        for t in sched.timesteps:
            world, fused = yield from predict(x_t, t)
            fused_t = torch.as_tensor(fused, dtype=torch.float32, device=dev)
            x0_std = model.standardize(stage, fused_t)
            x_t = self._step(sched, x0_std, t, x_t, gens)
            if guide and cfg.guidance_kind == "official":  # the release guides the sample, not x0
                x0_m = fused_t.flatten(0, 1)
                x_t = model.guide_sample(x_t.flatten(0, 1), x0_m, actor_m.flatten(0, 1),
                                         cfg.guidance).reshape(x_t.shape)
            t_prev = sched.previous(t)
            if has_mask and t_prev >= 0:
                if mixes:
                    targets_std = model.standardize(stage, torch.where(mask_t, targets_m, fused_t))
                noised = sched.add_noise(targets_std, self._randn(gens, shape), t_prev)
                x_t = torch.where(mask_t, noised, x_t)
                if clean_t is not None:
                    x_t = torch.where(clean_t, targets_std, x_t)
        return world, fused

    def _step(self, sched, x0, t, x_t, gens):
        if not sched.stochastic:  # no noise drawn: one call on the batch (multistep solvers need it)
            return sched.step(x0, t, x_t)[0]
        # per-variation generators keep variation k equal to a single run with seed + k
        prevs = [sched.step(x0[k], t, x_t[k], generator=g)[0] for k, g in enumerate(gens)]
        return torch.stack(prevs)


class ContinuedRun(_Steps):
    """A long clip's windows sampled one after another (`sampler.long_clips = "continue"`): each
    a `SamplingRun` of its own on its actor frames, keyed (all joints) on the frames it shares
    with the clip made so far, plus the user's keys there. Variations run one after another
    (each window's keys are its own)."""

    continuing = True

    def __init__(self, sampler: ReactionSampler, actor: np.ndarray, constraints: Constraints | None,
                 variations: int, seed: int):
        self.sampler, self.actor, self.constraints = sampler, actor, constraints
        self.variations, self.seed = variations, seed
        self.spans = self._continued_spans()
        self.starts = [s0 for s0, _ in self.spans]
        stages = 2 if sampler.model.hand is not None else 1
        self.total = len(self.starts) * stages * sampler.steps_per_stage() * variations
        self.result: np.ndarray | None = None
        self._counter = 0
        self._iter = self._continue()

    def _continue(self) -> Iterator[Progress]:
        """Windows in order; window i of variation k draws its noise from seed + k + CONTINUE_SEED_STRIDE * i."""
        W, N = self.sampler.model.window, len(self.actor)
        out = []
        for k in range(self.variations):
            clip = np.zeros((N,) + self.actor.shape[1:], dtype=np.float32)
            made = 0
            for i, (s0, end) in enumerate(self.spans):
                mask = np.zeros((W, self.actor.shape[1]), dtype=bool)
                positions = np.zeros((W, self.actor.shape[1], 3))
                if self.constraints is not None:
                    mask[:], positions[:] = self.constraints.mask[s0:s0 + W], self.constraints.positions[s0:s0 + W]
                known = made - s0                          # frames of this window already made (>= 0)
                if known > 0:
                    mask[:known], positions[:known] = True, clip[s0:made]
                keys = Constraints(mask, positions) if mask.any() else None
                sub = SamplingRun(self.sampler, self.actor[s0:s0 + W], keys, 1,
                                  self.seed + k + CONTINUE_SEED_STRIDE * i, continues=known, clip_actor=self.actor)
                for p in sub:
                    self._counter += 1
                    yield Progress(p.stage, self._counter, self.total, i, len(self.starts))
                clip[made:end] = sub.result[0, made - s0:end - s0]
                made = end
            out.append(clip)
        self.result = np.stack(out)

    def _continued_spans(self) -> list[tuple[int, int]]:
        """(window start, end of the frames kept from it) of each continuing window. A key just
        after a window's end would be reached in the next window's first free frames: its network
        keeps to its own pose until then and the whole residual is eased in over the falloff (the
        demo's raised-arm key gives fingertip steps of 104 mm/frame that way). So a
        window that would end within `lead` frames before a key ends `lead` frames before it,
        and the next one approaches the key over all its new frames but one: lead = W - context -
        2 (the key on its last-but-one frame), at least `constraint_falloff` while the key stays
        within the window."""
        W, N = self.sampler.model.window, len(self.actor)
        falloff, context = self.sampler.config.constraint_falloff, self.sampler.config.continue_context
        lead = min(max(falloff, W - context - 2), W - context - 1)
        keyed = np.flatnonzero(self.constraints.mask.any(-1)) if self.constraints is not None else np.zeros(0, int)
        spans, made = [], 0
        while made < N:
            s0 = min(max(made - context, 0), N - W)
            end = s0 + W
            late = keyed[(keyed >= end) & (keyed < end + lead)]
            if len(late) and end < N and late[0] - lead > made:
                end = int(late[0]) - lead
            spans.append((s0, end))
            made = end
        return spans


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
