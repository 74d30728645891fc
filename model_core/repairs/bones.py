"""A continued window's bones keep the lengths of the clip so far."""
from __future__ import annotations

from dataclasses import dataclass

from ..rig.solve import bone_lengths, with_bone_lengths
from .base import RunContext, StepFix
from .feet import body_leg_chains


@dataclass(frozen=True)
class KeepBoneLengths:
    """Every bone of a continued window at its length over the frames known from the clip so far,
    the ankles kept where they are (the leg re-solved): the network's feet stray from its knees by a
    few centimetres a window, and carried on as known frames that adds up over a long clip."""

    name: str = "bone lengths"

    def begin(self, run: RunContext) -> StepFix | None:
        """The length keeper of a continued window (None elsewhere, or with no frames known yet)."""
        if not run.continues:
            return None
        bones, legs = run.skeleton.body_bones, body_leg_chains(run.skeleton)
        lengths = bone_lengths(run.body_targets[:run.continues], bones)
        return lambda world, x0: with_bone_lengths(world, bones, lengths, legs)
