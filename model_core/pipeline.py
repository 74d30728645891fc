"""ReactionPipeline: the actor at its own fps plus constraints at its frames -> the reactor at that fps.

The one generation path that the CLI (`generate.py`) and the add-on (`remos_blender/model_bridge.py`)
both call, shaped like a diffusers pipeline around its scheduler: the pipeline owns the steps
around the denoising loop, `sampler.ReactionSampler` owns the loop. The stages, in order:

1. `resample_in`: the actor's frames -> model frames covering the WHOLE clip (the last model
   frame may sit just past the clip's end, clamped), so no actor frame is left out; the actor
   (and the pins and keys) moved down onto the training data's floor (`floor_lift`).
2. `model_constraints`: pins and keys at the actor's frames -> model frames (a pin stays on
   every model frame inside its run, a key moves whole to the nearest model frame).
3. `run`: the sampler's generator (Progress per denoising step; close it to cancel), with the
   repairs the sampler config asks for attached (`repairs.attached_repairs`: bone lengths,
   continued-window join, root pace, reach timing, clearance, forward travel, planted feet,
   contact guidance, reach to pins).
4. `raw`: model frames -> the actor's frames (same fps, same frame count), lifted back onto the
   actor's floor.
5. `cleanup`: each callable in `cleanup_stages`, in order, on (K, F, J, 3) joints at the
   actor's frames (the contact cleanup, then the offered hands met again).
6. `fit`: to the target rig's segment lengths (`rig.fit.fit_to_rig`), meeting the pins and keys
   exactly; without a target rig the pinned/keyed joints are set onto their targets.

All arrays are model space: Y-up metres, the checkpoint skeleton's joint order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from .config import CleanupConfig, ConfigError, SamplerConfig
from .limits import (DEFAULT_LIMITS, InputError, Limits, check_finite_positions, check_finite_result, check_steps,
                     estimate_sampling_bytes, model_frame_count)
from .motion.resample import frame_times, resample_constraints, sample_at
from .motion.single import off_floor
from .repairs import RootPace, attached_repairs
from .repairs.cleanup import contact_cleanup
from .repairs.timing import offered_hands_cleanup
from .rig.fit import body_height, fit_to_rig
from .sampler import Constraints, ContinuedRun, Progress, ReactionSampler, SamplingRun
from .skeleton import Skeleton


class PipelineError(ValueError):
    """The inputs cannot be generated from; the message says what is wrong."""


class HeightError(PipelineError):
    """A body's height is implausible (wrong units); front ends add the option that fixes it."""

    def __init__(self, role: str, height: float, low: float, high: float):
        self.role, self.height = role, height
        super().__init__(f"the {role} is {height:.3g} m tall (from its joint chains), outside the plausible "
                         f"{low:g}-{high:g} m: its units are probably wrong")


@dataclass(frozen=True)
class PipelineConfig:
    """How one generation runs around the sampler (the loop's own settings are `SamplerConfig`)."""

    variations: int = 1
    seed: int = 0
    device: str = "auto"
    check_height: bool = True       # refuse bodies outside [min_height, max_height] metres
    min_height: float = 0.5
    max_height: float = 2.6

    def __post_init__(self) -> None:
        if isinstance(self.variations, bool) or not isinstance(self.variations, int) or self.variations < 1:
            raise ConfigError(f"pipeline.variations must be a positive integer, got {self.variations!r}")
        if not 0 < self.min_height < self.max_height:
            raise ConfigError("pipeline heights need 0 < min_height < max_height (metres)")


@dataclass(frozen=True)
class ReactionRequest:
    """One generation's inputs, model space (Y-up metres, the skeleton's joint order)."""

    actor: np.ndarray                     # (F, J, 3) at `fps`
    fps: float
    targets: Constraints | None = None    # pins/keys at the actor's frames (F rows)
    rest: np.ndarray | None = None        # (J, 3) the target rig's rest joints: fit to its lengths
    first_frame: int = 0                  # the user's number of the first frame, for messages
    frame_label: str = "frame"            # "file frame" (CLI), "scene frame" (add-on)

    @property
    def frames(self) -> int:
        """F, the actor's frame count (the reactor gets the same)."""
        return int(np.shape(self.actor)[0])


CleanupStage = Callable[[np.ndarray, ReactionRequest, Skeleton], np.ndarray]
"""(joints (K, F, J, 3) at the actor's frames, the request, the skeleton) -> joints, same shape."""


def model_constraints(targets: Constraints | None, fps: float, model_fps: float) -> Constraints | None:
    """Pins/keys at the actor's frames -> the sampler's Constraints at model frames (cover the clip)."""
    if targets is None or not np.asarray(targets.mask).any():
        return None
    mask, positions = resample_constraints(targets.mask, targets.positions, fps, model_fps, cover=True)
    return Constraints(mask, positions)


class ReactionPipeline:
    """A checkpoint's sampler plus the stages around it; reusable across requests."""

    def __init__(self, model, sampler: SamplerConfig | None = None, config: PipelineConfig | None = None,
                 limits: Limits | None = None, cleanup: CleanupConfig | None = None):
        self.model = model
        self.config = config or PipelineConfig()
        self.limits = limits or DEFAULT_LIMITS
        sampler = sampler or model.config.sampler
        cleanup = model.config.cleanup if cleanup is None else cleanup
        try:
            if sampler.method == "ddim" and model.objective != "regression":
                check_steps("ddim", sampler.steps, model.schedule.num_steps)
            self.sampler = ReactionSampler(model, sampler, device=self.config.device,
                                           repairs=attached_repairs(sampler, cleanup))
        except ValueError as exc:  # steps past the schedule, unavailable device, overlap >= window
            raise PipelineError(str(exc)) from None
        self.cleanup_stages: list[CleanupStage] = []
        if cleanup.enabled:  # smoothing, bones, floor, planted feet, eased pins/keys
            falloff = sampler.constraint_falloff / self.fps
            self.cleanup_stages.append(contact_cleanup(cleanup, falloff, RootPace.from_config(sampler)))
            if sampler.reach_timing:   # the offered hands met again after it
                self.cleanup_stages.append(offered_hands_cleanup())

    @property
    def skeleton(self) -> Skeleton:
        """The checkpoint's skeleton (the joint order of every array)."""
        return self.model.skeleton

    @property
    def fps(self) -> float:
        """The model's frame rate."""
        return float(self.model.fps)

    # ---- the stages ------------------------------------------------------------------------
    def model_frames(self, frames: int, fps: float) -> np.ndarray:
        """Fractional actor frame of each model frame; they cover the whole clip."""
        return frame_times(frames, fps, self.fps, cover=True)

    def resample_in(self, actor: np.ndarray, fps: float) -> np.ndarray:
        """(F, J, 3) at fps -> (M, J, 3) at the model's fps."""
        return sample_at(np.asarray(actor, dtype=np.float64), self.model_frames(len(actor), fps))

    def model_constraints(self, targets: Constraints | None, fps: float) -> Constraints | None:
        """Actor-frame pins/keys -> model-frame Constraints (None when nothing is constrained)."""
        return model_constraints(targets, fps, self.fps)

    def resample_out(self, results: np.ndarray, frames: int, fps: float) -> np.ndarray:
        """(K, M, J, 3) at the model's fps -> (K, F, J, 3) at the actor's `frames` frames."""
        back = np.arange(frames) * (self.fps / fps)
        return np.stack([sample_at(np.asarray(r, dtype=np.float64), back) for r in results])

    def check_result(self, joints: np.ndarray, request: ReactionRequest) -> None:
        """InputError naming the stage (body or hand) when the sampled joints hold NaN or inf."""
        check_finite_result(joints, self.skeleton, request.first_frame, request.frame_label)

    def cleanup(self, joints: np.ndarray, request: ReactionRequest) -> np.ndarray:
        """Run `cleanup_stages` in order on (K, F, J, 3) joints at the actor's frames."""
        for stage in self.cleanup_stages:
            joints = stage(joints, request, self.skeleton)
        return joints

    def fit(self, joints: np.ndarray, request: ReactionRequest) -> np.ndarray:
        """(K, F, J, 3) -> the target rig's lengths, meeting pins and keys exactly."""
        targets = request.targets
        if request.rest is None:
            if targets is None:
                return joints
            return np.where(np.asarray(targets.mask)[None, ..., None], np.asarray(targets.positions)[None], joints)
        pair = None if targets is None else (targets.mask, targets.positions)
        return np.stack([fit_to_rig(j, request.rest, self.skeleton, pair) for j in joints])

    def raw(self, results: np.ndarray, request: ReactionRequest) -> np.ndarray:
        """(K, F, J, 3) the sampler's (K, M, J, 3) output at the actor's frames, on the actor's floor
        (`floor_lift`): the reactor before the cleanup and the fit."""
        return self.resample_out(results, request.frames, request.fps) + self.floor_lift(request)

    def finish(self, results: np.ndarray, request: ReactionRequest) -> np.ndarray:
        """Stages 4-6 on the sampler's (K, M, J, 3) output."""
        joints = self.raw(results, request)
        self.check_result(joints, request)
        return self.fit(self.cleanup(joints, request), request)

    # ---- running ---------------------------------------------------------------------------
    def check(self, request: ReactionRequest) -> None:
        """Raise PipelineError unless the request fits this checkpoint (shapes, fps, heights)."""
        skel, actor = self.skeleton, np.asarray(request.actor)
        if actor.ndim != 3 or actor.shape[1:] != (skel.num_joints, 3) or actor.shape[0] < 1:
            raise PipelineError(f"actor joints must have shape (frames, {skel.num_joints}, 3) for the "
                                f"{skel.name!r} skeleton; got {actor.shape}")
        if not (np.isfinite(request.fps) and request.fps > 0):
            raise PipelineError(f"the actor's fps must be a positive number, got {request.fps}")
        try:
            check_finite_positions(actor, skel.joint_names, "the actor", request.first_frame, request.frame_label)
            self.check_limits(request)
        except InputError as exc:
            raise PipelineError(str(exc)) from None
        if request.targets is not None:
            try:
                request.targets.validate(actor.shape[0], skel.num_joints)
            except ValueError as exc:
                raise PipelineError(f"pins/keys: {exc}") from None
        if request.rest is not None and np.shape(request.rest) != (skel.num_joints, 3):
            raise PipelineError(f"the target rig's rest joints must have shape ({skel.num_joints}, 3); "
                                f"got {np.shape(request.rest)}")
        if self.config.check_height:
            for role, pose in (("actor", actor[0]), ("target rig", request.rest)):
                if pose is not None:
                    self.check_height(pose, role)

    def check_limits(self, request: ReactionRequest) -> None:
        """InputError when the run is over a resource limit (clip length, variations, seed, memory)."""
        cfg, limits = self.config, self.limits
        limits.check_variations(cfg.variations)
        limits.check_seed(cfg.seed, cfg.variations)
        limits.check_duration(request.frames, request.fps)
        model_frames = model_frame_count(request.frames, request.fps, self.fps)
        limits.check_memory(estimate_sampling_bytes(self.model, model_frames, request.frames, cfg.variations),
                            f"{cfg.variations} variation(s) of {request.frames} frames")

    def check_height(self, pose: np.ndarray, role: str) -> float:
        """The body height of one pose (J, 3) in metres; HeightError when implausible."""
        height = body_height(pose, self.skeleton)
        low, high = self.config.min_height, self.config.max_height
        if not low <= height <= high:
            raise HeightError(role, height, low, high)
        return height

    def floor_lift(self, request: ReactionRequest) -> np.ndarray:
        """(3,) the shift (m, along Y) from the training data's floor to the actor's
        (`motion.single.off_floor`: none within the training data's own spread): the network samples
        beside an actor on the floor it learned, and the reactor it makes is lifted onto the actor's,
        so a file whose floor is not at zero gets a reactor on its floor, cleanup or not."""
        return np.array([0.0, off_floor(request.actor, self.skeleton), 0.0])

    def run(self, request: ReactionRequest) -> "PipelineRun":
        """Prepare a run (checks the inputs; nothing is sampled until it is iterated)."""
        self.check(request)
        lift = self.floor_lift(request)
        actor = self.resample_in(np.asarray(request.actor, np.float64) - lift, request.fps)
        targets = request.targets
        if targets is not None:
            targets = Constraints(np.asarray(targets.mask), np.asarray(targets.positions, np.float64) - lift)
        constraints = self.model_constraints(targets, request.fps)
        try:
            sampling = self.sampler.run(actor, constraints=constraints, variations=self.config.variations,
                                        seed=self.config.seed)
        except ValueError as exc:
            raise PipelineError(str(exc)) from None
        return PipelineRun(self, request, sampling, actor.shape[0])

    def __call__(self, request: ReactionRequest) -> np.ndarray:
        """Generate synchronously: (K, F, J, 3) reactor joints at the actor's fps."""
        return self.run(request).run_to_end()


@dataclass
class PipelineRun:
    """One generation in progress: iterate for Progress, close() to cancel, then read `.result`."""

    pipeline: ReactionPipeline
    request: ReactionRequest
    sampling: SamplingRun | ContinuedRun
    model_frames: int
    result: np.ndarray | None = None       # (K, F, J, 3) once the iteration has ended
    _steps: Iterator[Progress] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._steps = self._generate()

    @property
    def total(self) -> int:
        """Denoising steps in the whole run (over stages and windows)."""
        return self.sampling.total

    def _generate(self) -> Iterator[Progress]:
        yield from self.sampling
        self.result = self.pipeline.finish(self.sampling.result, self.request)

    def __iter__(self) -> Iterator[Progress]:
        return self._steps

    def __next__(self) -> Progress:
        return next(self._steps)

    def close(self) -> None:
        """Cancel: stop sampling; `.result` stays None."""
        self._steps.close()
        self.sampling.close()

    def run_to_end(self) -> np.ndarray:
        """Advance to the end and return the result."""
        for _ in self._steps:
            pass
        return self.result
