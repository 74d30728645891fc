"""The shipped settings give the reactors saved in tests/core/data/shipped_reactors.npz.

The arrays were made with the product's default settings (the starter's stored sampler and
cleanup config at Fast quality: DPM-Solver++ 5 steps) on the demo handshake and a walk,
raw and cleaned, with a pinned wrist and with two full-pose keys, seeds 0 and 1. Any change
to the sampler, its repairs or the cleanup that moves these outputs fails here; a change
meant to move them replaces the file and says why in its commit.
"""
from pathlib import Path

import numpy as np
import pytest

from model_core.checkpoint import load_checkpoint
from model_core.choreography import handshake_actor, walking_actor
from model_core.pipeline import ReactionRequest
from model_core.sampler import Constraints
from model_core.settings import GenerationSettings, make_pipeline

REFERENCE = Path(__file__).parent / "data" / "shipped_reactors.npz"
STARTER = Path(__file__).parents[2] / "model_core" / "checkpoints" / "remos_cmu_starter.pt"
TOLERANCE_M = 1e-4   # float32 noise across BLAS builds; a real change moves joints by centimetres


def _cases():
    """name -> (actor (F, J, 3), constraints or None, clean_up) of each saved case."""
    hand, skel = handshake_actor(fps=30, seconds=3)
    walk, _ = walking_actor(fps=30, seconds=3)
    wrist = skel.index("RightHand")
    pin_mask = np.zeros(hand.shape[:2], dtype=bool)
    pin_mask[30:60, wrist] = True
    pin_pos = hand + np.array([0.0, 0.0, 0.6])
    key_mask = np.zeros(walk.shape[:2], dtype=bool)
    key_mask[[20, 60]] = True
    key_pos = walk + np.array([0.8, 0.0, 0.0])
    return {
        "handshake": (hand, None, True),
        "walk": (walk, None, True),
        "handshake_pinned": (hand, Constraints(pin_mask, pin_pos), True),
        "walk_keyed": (walk, Constraints(key_mask, key_pos), True),
        "walk_raw": (walk, None, False),
    }


@pytest.fixture(scope="module")
def starter():
    return load_checkpoint(STARTER)


@pytest.mark.parametrize("name", ["handshake", "walk", "handshake_pinned", "walk_keyed", "walk_raw"])
def test_the_shipped_settings_give_the_saved_reactors(starter, name):
    actor, constraints, clean_up = _cases()[name]
    reference = np.load(REFERENCE)
    for seed in (0, 1):
        pipe = make_pipeline(starter, GenerationSettings(seed=seed, clean_up=clean_up))
        got = pipe(ReactionRequest(actor, 30.0, constraints))
        want = reference[f"{name}_seed{seed}"]
        assert got.shape == want.shape
        worst = float(np.abs(got - want).max())
        assert worst <= TOLERANCE_M, f"{name} seed {seed}: joints moved up to {worst * 1000:.2f} mm"
