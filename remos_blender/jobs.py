"""A generation advanced a few denoising steps at a time, so a timer tick stays short."""
from __future__ import annotations

import time

import numpy as np

from . import model_bridge


class GenerationJob:
    """Plan -> SamplingRun advanced by `tick()` -> `finish()` bakes, or `cancel()` writes nothing."""

    def __init__(self, plan: model_bridge.Plan, budget_s: float = 0.08, max_steps_per_tick: int = 8):
        self.plan = plan
        self.budget_s = budget_s                # target wall time of one tick
        self.max_steps_per_tick = max_steps_per_tick
        self.steps_per_tick = 1                 # adapted from the measured step time
        self.steps_done = 0
        self.stage, self.step, self.total = "", 0, 0
        self.result: np.ndarray | None = None
        self.cancelled = False
        self.tick_seconds: list[float] = []
        self._run = None
        self._iter = None
        self._step_s = None                     # running mean of one step's seconds

    @property
    def done(self) -> bool:
        """Sampling finished (result ready)."""
        return self.result is not None

    def start(self) -> "GenerationJob":
        """Create the sampling run (no denoising yet)."""
        self._run = self.plan.start()
        self._iter = iter(self._run)
        return self

    def tick(self) -> bool:
        """Advance at most `steps_per_tick` (<= max_steps_per_tick) steps; True when done."""
        if self.done or self.cancelled:
            return self.done
        t0 = time.perf_counter()
        for _ in range(self.steps_per_tick):
            s0 = time.perf_counter()
            try:
                progress = next(self._iter)
            except StopIteration:
                self.result = np.asarray(self._run.result)
                self.plan.release()
                break
            except BaseException:   # a failing step (or Ctrl+C) gives torch's thread count back too
                self.plan.release()
                raise
            self._record(progress, time.perf_counter() - s0)
            if time.perf_counter() - t0 >= self.budget_s:
                break
        self.tick_seconds.append(time.perf_counter() - t0)
        self._adapt()
        return self.done

    def _record(self, progress, seconds: float) -> None:
        self.steps_done += 1
        self.stage, self.step, self.total = progress.stage, progress.step, progress.total
        # the first step pays for warm-up; let later steps dominate the estimate quickly
        self._step_s = seconds if self._step_s is None else 0.5 * self._step_s + 0.5 * seconds

    def _adapt(self) -> None:
        if self._step_s:
            fit = int(self.budget_s / max(self._step_s, 1e-6))
            self.steps_per_tick = max(1, min(self.max_steps_per_tick, fit))

    @property
    def fraction(self) -> float:
        """Overall progress in [0, 1] across the cascade's stages."""
        if self.done:
            return 1.0
        if not self.total:
            return 0.0
        return min(1.0, self.step / self.total)   # Progress.step counts over stages and windows

    def message(self) -> str:
        """One line for the status bar."""
        if self.done:
            return "ReMoS: baking"
        if not self.total:
            return "ReMoS: starting"
        return (f"ReMoS: {self.stage} {self.step}/{self.total} ({self.fraction:.0%}), "
                "Esc to cancel")

    def cancel(self) -> None:
        """Stop sampling; the scene is untouched because nothing was written yet."""
        self.cancelled = True
        if self._run is not None:
            self._run.close()
        self.plan.release()

    def run_to_end(self) -> np.ndarray:
        """Tick until done (scripts and tests)."""
        while not self.tick():
            if self.cancelled:
                raise RuntimeError("the job was cancelled")
        return self.result

    def finish(self, context) -> list:
        """Bake the result into new reactor actions (the only step that writes the scene)."""
        if not self.done:
            raise RuntimeError("finish() called before sampling ended")
        return model_bridge.finish(context, self.plan, self.result)
