"""Repairs: named corrections of the reactor, during sampling and after it.

The sampler (`model_core.sampler`) only denoises: windows, schedulers, the model's own guidance
and constraint inpainting. At every body step it hands its fused world estimate to the repairs
the pipeline attached, in order, then meets the pins and keys. Each repair is one object with
its own small config (`base.Repair`):

- `KeepBoneLengths` (bones.py): a continued window's bones at the clip's lengths so far;
- `JoinContinuedWindow` (join.py): a continued window carries on from its known frames;
- `BoundRootPace` (pace.py): the root travels no faster than the windows or the actor allow;
- `ReachTiming` (timing.py): a hand the actor offers is met by the reactor's, for as long as it is offered;
- `KeepClearance` (clearance.py): the reactor steps aside instead of walking through the actor;
- `TravelForward` (travel.py): above a slow walk the reactor faces where it travels;
- `HoldPlantedFeet` (feet.py): planted feet stay put while the network denoises around them;
- `ContactGuidance` (contact.py): interacting hands pulled together;
- `ReachPins` (reach.py): the body walks over to a pinned wrist, the arm bends onto it.

`attached_repairs` is the list a sampler config asks for. The after-run cleanup
(`cleanup.clean_reaction`: smoothing, bone lengths, floor, planted or stepping feet) is the
pipeline's `cleanup` stage; `timing.offered_hands_cleanup` then meets the offered hands again.
"""
from __future__ import annotations

from ..config import CleanupConfig, SamplerConfig
from .base import Repair, RunContext, StepFix
from .bones import KeepBoneLengths
from .clearance import KeepClearance
from .contact import ContactGuidance
from .feet import HoldPlantedFeet
from .join import JoinContinuedWindow
from .pace import BoundRootPace, RootPace
from .reach import ReachPins
from .timing import ReachTiming
from .travel import TravelForward

__all__ = ["Repair", "RunContext", "StepFix", "RootPace", "KeepBoneLengths", "JoinContinuedWindow",
           "BoundRootPace", "KeepClearance", "TravelForward", "HoldPlantedFeet", "ContactGuidance", "ReachTiming", "ReachPins", "attached_repairs"]


def attached_repairs(sampler: SamplerConfig, cleanup: CleanupConfig) -> list[Repair]:
    """The repairs, in the order they run, that `sampler` asks for (feet found by `cleanup`'s contact
    thresholds)."""
    pace = RootPace.from_config(sampler)
    repairs: list[Repair] = [KeepBoneLengths(), JoinContinuedWindow(pace.walk if pace.bounded else 0.0),
                             BoundRootPace(pace)]
    if sampler.reach_timing:
        repairs.append(ReachTiming(pace.approach))
    if sampler.clearance > 0:
        repairs.append(KeepClearance(sampler.clearance))
    if sampler.forward_speed > 0:
        repairs.append(TravelForward(sampler.forward_speed))
    if sampler.plant_feet:
        repairs.append(HoldPlantedFeet(cleanup))
    if sampler.contact_guidance > 0:
        repairs.append(ContactGuidance(sampler.contact_guidance, sampler.contact_threshold))
    repairs.append(ReachPins(pace))
    return repairs
