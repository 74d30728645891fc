"""Sanity limits and field checks for everything a run reads, applied before any big allocation.

`Limits` holds the one default of every resource limit (the CLI's `--set limits.max_minutes=M`,
`limits.max_variations=K` and `limits.max_memory_gb=G` override them). The check functions raise `InputError`
with one line that says what is wrong and what to do; the CLI turns it into exit code 2.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

GIB = 1024 ** 3


class InputError(ValueError):
    """Bad input or a limit exceeded; the message says what to fix (exit code 2 in the CLI)."""


@dataclass(frozen=True)
class Limits:
    """Resource limits of one generation; raise them only when a run really needs more."""

    max_minutes: float = 30.0      # clip length (54,000 model frames at 30 fps)
    max_variations: int = 64       # samples per run
    max_memory_gb: float = 0.0     # estimated peak; 0 means 80 % of the memory available at the start
    min_fps: float = 1.0           # frame rates of files and checkpoints
    max_fps: float = 1000.0
    max_window: int = 1024         # a checkpoint's window (frames per denoising pass)
    max_seed: int = 2 ** 63 - 1    # torch generators take 64-bit seeds; seed + k must fit
    max_input_mb: float = 1024.0   # an .npz input's arrays, decompressed (a 30 min clip at 120 fps: ~160 MB)
    max_checkpoint_mb: float = 4096.0   # a checkpoint's contents, decompressed
    max_diffusion_steps: int = 10_000   # a schedule longer than this is a damaged file (the paper's: 500)

    def __post_init__(self) -> None:
        if not (self.max_minutes > 0 and math.isfinite(self.max_minutes)):
            raise InputError(f"limits.max_minutes must be a positive number, got {self.max_minutes}")
        if self.max_variations < 1:
            raise InputError(f"limits.max_variations must be at least 1, got {self.max_variations}")
        if not (self.max_memory_gb >= 0 and math.isfinite(self.max_memory_gb)):
            raise InputError(f"limits.max_memory_gb must be a positive number (0: automatic), got {self.max_memory_gb}")

    def check_duration(self, frames: int, fps: float, what: str = "the actor clip") -> None:
        """Refuse a clip longer than max_minutes (checked before it is resampled or even FK'd)."""
        minutes = (frames - 1) / fps / 60.0
        if minutes > self.max_minutes:
            raise InputError(f"{what} lasts {minutes:.3g} min ({frames} frames at {fps:g} fps), over the "
                             f"{self.max_minutes:g} min limit; check its frame time, cut it, or raise the "
                             "limit with --set limits.max_minutes=M")

    def check_variations(self, variations: int) -> None:
        """Refuse fewer than one or more than max_variations samples."""
        if isinstance(variations, bool) or not isinstance(variations, (int, np.integer)) or variations < 1:
            raise InputError(f"--variations must be a whole number of at least 1, got {variations!r}")
        if variations > self.max_variations:
            raise InputError(f"--variations {variations} is over the limit of {self.max_variations} samples per "
                             "run (each writes its own output); use fewer, or raise it with --set limits.max_variations=K")

    def check_seed(self, seed: int, variations: int = 1) -> None:
        """Seeds seed..seed+variations-1 must be 64-bit generator seeds."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0 \
                or seed + variations - 1 > self.max_seed:
            raise InputError(f"--seed must be a whole number from 0 to {self.max_seed - variations + 1} "
                             f"(variation k uses seed + k), got {seed}")

    def memory_budget(self) -> int:
        """Bytes a run may use: max_memory_gb, or 80 % of the memory available now."""
        if self.max_memory_gb > 0:
            return int(self.max_memory_gb * GIB)
        available = available_memory()
        return int(0.8 * available) if available else 64 * GIB

    def check_memory(self, estimate: int, what: str) -> None:
        """Refuse a run whose estimated peak memory is over the budget."""
        budget = self.memory_budget()
        if estimate > budget:
            raise InputError(f"{what} would need about {estimate / GIB:.3g} GiB of memory, over the "
                             f"{budget / GIB:.3g} GiB allowed; use fewer variations or a shorter clip, "
                             "or raise it with --set limits.max_memory_gb=G")


DEFAULT_LIMITS = Limits()


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (MemAvailable), or None when unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def model_frame_count(frames: int, fps: float, model_fps: float) -> int:
    """How many model frames cover a clip of `frames` at `fps` (resample.frame_times, cover=True),
    computed without allocating them."""
    return int(math.ceil((frames - 1) * model_fps / fps - 1e-6)) + 1


# ---- fields ------------------------------------------------------------------------------------
def number_problem(value, what: str, low: float, high: float) -> str | None:
    """Why `value` is not a real number in [low, high], or None when it is."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return f"{what} must be a number, not {value!r}"
    value = float(value)
    if not math.isfinite(value):
        return f"{what} must be a finite number, not {value}"
    if not low <= value <= high:
        return f"{what} is {value:g}, outside the plausible {low:g} to {high:g}"
    return None


def check_fps(value, what: str, limits: Limits = DEFAULT_LIMITS) -> float:
    """A frame rate as a float, or InputError naming the field."""
    problem = number_problem(value, f"{what} fps", limits.min_fps, limits.max_fps)
    if problem:
        raise InputError(problem)
    return float(value)


def check_guidance(value: float, flag: str = "--guidance") -> float:
    """Spatial guidance strength: a finite number >= 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise InputError(f"{flag} must be a finite number >= 0 (paper: 1e-3; 0 turns guidance off), got {value}")
    return float(value)


def check_steps(method: str, steps: int | None, diffusion_steps: int) -> None:
    """DDIM takes 1..T steps; DDPM always runs all T, so an explicit other count is an error."""
    if steps is None:
        return
    if method == "ddpm":
        if steps != diffusion_steps:
            raise InputError(f"sampler.method ddpm always runs all {diffusion_steps} steps of the checkpoint's "
                             f"schedule; drop sampler.steps={steps} or use sampler.method=ddim with it")
        return
    if not 1 <= steps <= diffusion_steps:
        raise InputError(f"sampler.steps (denoising steps) must be from 1 to {diffusion_steps} (the checkpoint's "
                         f"diffusion steps) for DDIM and DPM-Solver++, got {steps}")


def check_finite_positions(positions: np.ndarray, joint_names, what: str, first_frame: int = 0,
                           label: str = "file frame") -> None:
    """Raise InputError at the first NaN/inf joint, in the user's frame numbering."""
    finite = np.isfinite(positions).all(axis=-1)
    if not finite.all():
        frame, joint = (int(v) for v in np.argwhere(~finite)[0])
        name = joint_names[joint] if joint < len(joint_names) else f"#{joint}"
        raise InputError(f"{what} has NaN or inf positions, first at {label} {first_frame + frame} "
                         f"(joint {name!r}); fix or remove those frames")


def check_finite_result(results: np.ndarray, skeleton, first_frame: int = 0, label: str = "file frame") -> None:
    """Raise InputError when the sampled reactor (K, F, J, 3) holds NaN/inf, naming the stage."""
    for stage, joints in (("body", skeleton.body_indices), ("hand", skeleton.hand_indices)):
        if len(joints) == 0:
            continue
        bad = ~np.isfinite(results[:, :, list(joints)]).all(axis=-1)
        if bad.any():
            k, frame, j = (int(v) for v in np.argwhere(bad)[0])
            name = skeleton.joint_names[list(joints)[j]]
            fix = ("the checkpoint may hold damaged weights or the guidance is too strong: try the default "
                   "guidance strength, another seed or another checkpoint" if stage == "body" else
                   "the checkpoint's hand stage may be damaged or untrained: try another seed or checkpoint")
            raise InputError(f"the {stage} stage produced NaN or inf (variation {k + 1}, {label} "
                             f"{first_frame + frame}, joint {name!r}); nothing was written; {fix}")


# ---- checkpoints -------------------------------------------------------------------------------
_MODEL_SIZES = {"d_model": 8192, "decoder_layers": 64, "encoder_layers": 64, "heads": 128, "ffn": 65536}


def checkpoint_payload_problem(payload: dict, limits: Limits = DEFAULT_LIMITS) -> str | None:
    """Why a ReMoS checkpoint's metadata or weights cannot be used (None when they can)."""
    problem = number_problem(payload.get("fps"), "its fps", limits.min_fps, limits.max_fps)
    if problem:
        return f"{problem}; the file's metadata is damaged: re-export or re-train it"
    window = payload.get("window")
    if isinstance(window, bool) or not isinstance(window, int) or not 4 <= window <= limits.max_window:
        return (f"its window is {window!r} frames; a usable window is a whole number from 4 to "
                f"{limits.max_window}: the metadata is damaged, re-export or re-train it")
    config = payload.get("config")
    sections = config if isinstance(config, dict) else {}
    model = sections.get("model", {}) if isinstance(sections.get("model", {}), dict) else {}
    for key, cap in _MODEL_SIZES.items():
        value = model.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and value > cap:
            return f"its config declares model.{key} = {value} (at most {cap} is plausible): the file is damaged"
    diffusion = sections.get("diffusion", {}) if isinstance(sections.get("diffusion", {}), dict) else {}
    steps = diffusion.get("steps")
    if isinstance(steps, int) and not isinstance(steps, bool) and steps > limits.max_diffusion_steps:
        return (f"its config declares {steps} diffusion steps (at most {limits.max_diffusion_steps} is "
                "plausible; sampling them all would take hours): the file is damaged")
    state = payload.get("state_dict")
    if not isinstance(state, dict) or not state:
        return (f"its weights are a {type(state).__name__}, not a table of named tensors: the file is damaged "
                "or not a ReMoS checkpoint")
    import torch
    for name, tensor in state.items():
        if not isinstance(name, str) or not isinstance(tensor, torch.Tensor):
            return f"its weights hold {name!r}: {type(tensor).__name__}, not a named tensor: the file is damaged"
        if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
            return (f"its weights hold NaN or inf ({name}), e.g. from a training run that diverged; "
                    "re-train it or use another checkpoint")
    return statistics_problem(state)


# metres: the mean and spread of a joint's coordinate in the training windows
_STAT_RANGES = {"_mean": (-100.0, 100.0), "_std": (1e-6, 100.0)}


def statistics_problem(state: dict) -> str | None:
    """Why a state_dict's normalization statistics (`*_mean`, `*_std`: metres) are implausible, or None."""
    for name, tensor in state.items():
        if "." in name or not tensor.is_floating_point():
            continue
        for suffix, (low, high) in _STAT_RANGES.items():
            if name.endswith(suffix) and tensor.numel():
                lo, hi = float(tensor.min()), float(tensor.max())
                if lo < low or hi > high:
                    return (f"its statistics {name} range from {lo:.3g} to {hi:.3g}, outside the plausible "
                            f"{low:g} to {high:g} m: the file is damaged; re-export or re-train it")
    return None


def model_bytes(model) -> int:
    """Bytes of a (meta-device) model's parameters and buffers."""
    tensors = list(model.parameters()) + list(model.buffers())
    return int(sum(t.numel() * t.element_size() for t in tensors))


def estimate_sampling_bytes(model, model_frames: int, actor_frames: int, variations: int) -> int:
    """Rough peak bytes of sampling and writing K variations (one window's activations, the results).

    Measured with the starter on the 304-frame CMU clip (ru_maxrss over the ~250 MB of torch):
    about 7 MB per variation against 10 MB estimated; the check errs on the side of refusing.
    """
    cfg, skel = model.config.model, model.skeleton
    window = int(model.window)  # a shorter clip is padded to the full window
    tokens = window * max(skel.num_body, skel.num_hand, 1)
    # the sampler runs all windows of a clip together, `window_batch` (window, variation) items
    # per network call
    hop = max(window - min(max(model.config.sampler.window_overlap, 2 * window // 3), window - 1), 1)
    items = min(variations * (model_frames // hop + 2), model.config.sampler.window_batch)
    activations = items * tokens * (cfg.ffn + 12 * cfg.d_model) * 4 * 2
    attention = items * cfg.heads * tokens * tokens * 4   # when SDPA takes its math path
    results = variations * (model_frames + 4 * actor_frames) * skel.num_joints * 3 * 8
    writing = actor_frames * skel.num_joints * 30 * 8 * 3   # one BVH's FK and text at a time
    # each stage keeps its encoded actor windows (tokens and every decoder layer's keys/values)
    # for all steps, up to the sampler's budget
    from .sampler import ACTOR_CACHE_BYTES
    per_item = tokens * cfg.d_model * 4 * (1 + 2 * cfg.decoder_layers)
    kept = min(ACTOR_CACHE_BYTES, variations * (model_frames // hop + 2) * per_item)
    return int(activations + attention + results + writing + kept)
