"""The reactor stands on the actor's floor wherever that floor is, with the cleanup on or off."""
from __future__ import annotations

import numpy as np
import pytest

from model_core.choreography import handshake_actor
from model_core.research.interaction_quality import lowest_foot

FPS = 30.0


@pytest.fixture(scope="module")
def starter(starter_model):
    from model_core.threads import set_threads

    set_threads(0)
    return starter_model


def reactor(model, actor: np.ndarray, clean_up: bool) -> np.ndarray:
    from model_core.pipeline import ReactionRequest
    from model_core.settings import GenerationSettings, make_pipeline

    pipe = make_pipeline(model, GenerationSettings(seed=0, clean_up=clean_up))
    return pipe(ReactionRequest(actor, FPS))[0]


@pytest.mark.parametrize("lift", [1.0, -0.5])
def test_a_raw_reactor_stands_on_a_floor_that_is_not_at_zero(starter, lift):
    """A file whose floor sits 1 m up (a Character Creator BVH read without its root offset: -0.95 m)
    gets a raw reactor on that floor (before, it stood on zero: 1 m off)."""
    from model_core.motion.single import floor_offset

    actor = handshake_actor(fps=FPS, seconds=4.0)[0]
    actor = actor - [0.0, floor_offset(actor, starter.skeleton), 0.0]     # on the training data's floor
    lifted = actor + [0.0, lift, 0.0]
    raw = reactor(starter, lifted, clean_up=False)
    assert abs(lowest_foot(raw, lifted, starter.skeleton)) < 0.10
    # the same reactor, lifted with its actor
    np.testing.assert_allclose(raw, reactor(starter, actor, clean_up=False) + [0.0, lift, 0.0], atol=1e-3)
