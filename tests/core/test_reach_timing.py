"""Reach timing: the reactor's hand meets a hand the actor holds out, for as long as it is held out."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from model_core.choreography import handshake_actor
from model_core.repairs.reach import arm_chains
from model_core.repairs.timing import meet_offered_hands, offer_weights, palm_centres
from model_core.research.interaction_quality import hand_distance_out, hand_out, mirror, pelvis_facing, turn
from model_core.skeleton import preset

FPS = 30.0


@pytest.fixture(scope="module")
def skeleton():
    return preset("cmu")


@pytest.fixture(scope="module")
def demo_actor():
    return handshake_actor(fps=FPS, seconds=6.0)[0]


def facing_partner(actor: np.ndarray, skeleton, distance: float = 1.4) -> np.ndarray:
    """A reactor that stands where the actor's partner stands: the actor's first pose held, turned to face
    it `distance` m ahead of the actor's first frame (the demo actor walks half a metre toward it)."""
    pose = np.repeat(actor[:1], len(actor), 0)
    root = actor[0, skeleton.index(skeleton.root)]
    return turn(pose, 180.0, pivot=root) + distance * pelvis_facing(actor, skeleton)[0]


def hand_frame(actor, skeleton) -> int:
    out = hand_out(actor, skeleton)[:, 1]
    return int(np.flatnonzero(out)[len(np.flatnonzero(out)) // 2])


def test_an_offered_hand_is_found_while_it_is_held_out_and_eased_around_it(skeleton, demo_actor):
    reactor = facing_partner(demo_actor, skeleton)
    weights = offer_weights(demo_actor, reactor[:, skeleton.body_indices], skeleton, FPS)
    out = hand_out(demo_actor, skeleton)[:, 1]                 # the demo actor holds out its right hand
    assert weights[:, 0].max() == 0.0                          # the left is never offered
    assert (weights[out, 1] > 0.99).mean() > 0.9               # the right, for as long as it is out
    first, last = np.flatnonzero(out)[[0, -1]]
    assert weights[: first - 20, 1].max() == 0.0 and weights[last + 20:, 1].max() == 0.0
    assert 0.0 < weights[first - 8, 1] < 1.0                   # the reach starts before the hand is out
    assert np.abs(np.diff(weights[:, 1])).max() < 0.15         # eased: no frame jumps


def test_two_hands_held_out_or_a_partner_too_close_are_no_offer(skeleton, demo_actor):
    reactor = facing_partner(demo_actor, skeleton)
    both = demo_actor.copy()                                   # the left arm copies the right: a two-handed grip
    left = skeleton.indices(list(skeleton.left_arm) + list(skeleton.hand_left))
    right = skeleton.indices(list(skeleton.right_arm) + list(skeleton.hand_right))
    shift = demo_actor[:, [left[0]]] - demo_actor[:, [right[0]]]
    both[:, left] = demo_actor[:, right] + shift
    assert offer_weights(both, reactor[:, skeleton.body_indices], skeleton, FPS).max() == 0.0
    close = facing_partner(demo_actor, skeleton, distance=0.9)
    assert offer_weights(demo_actor, close[:, skeleton.body_indices], skeleton, FPS).max() == 0.0


def test_the_reactor_palm_meets_the_offered_palm_with_its_bones_kept(skeleton, demo_actor):
    reactor = facing_partner(demo_actor, skeleton, distance=1.3)
    weights = offer_weights(demo_actor, reactor[:, skeleton.body_indices], skeleton, FPS)
    arms = arm_chains(skeleton, body_only=False)
    from model_core.repairs.reach import hand_joints_by_wrist

    met = meet_offered_hands(reactor, demo_actor, weights, skeleton, arms, FPS, None, hand_joints_by_wrist(skeleton))
    full = weights[:, 1] >= 1.0
    gap = np.linalg.norm(palm_centres(met, skeleton)[:, None] - palm_centres(demo_actor, skeleton)[:, 1:2, None],
                         axis=-1).min((1, 2))
    assert np.median(gap[full]) < 0.03
    assert hand_distance_out(reactor, demo_actor, skeleton) > 0.3          # it could fail: the hands start apart
    for parent, child in ((arms[1][0], arms[1][1]), (arms[1][1], arms[1][2])):
        lengths = np.linalg.norm(met[:, child] - met[:, parent], axis=-1)
        np.testing.assert_allclose(lengths, lengths[0], atol=1e-6)
    untouched = weights.max(-1) == 0
    np.testing.assert_allclose(met[untouched], reactor[untouched])


def test_mirrored_the_other_hand_is_offered(skeleton, demo_actor):
    actor = mirror(demo_actor, skeleton)
    reactor = facing_partner(demo_actor, skeleton)
    weights = offer_weights(actor, mirror(reactor, skeleton)[:, skeleton.body_indices], skeleton, FPS)
    assert weights[:, 1].max() == 0.0 and weights[:, 0].max() == 1.0


@pytest.fixture(scope="module")
def starter_demo_reactors(demo_actor, starter_model):
    from model_core.pipeline import ReactionRequest
    from model_core.settings import GenerationSettings, make_pipeline
    from model_core.threads import set_threads

    set_threads(0)
    model = starter_model
    out = []
    for seed in (0, 1):
        pipe = make_pipeline(model, GenerationSettings(seed=seed))
        out.append(pipe(ReactionRequest(demo_actor, FPS))[0])
    return model.skeleton, out


def test_the_starter_meets_the_demo_actors_hand_and_lets_go_after(starter_demo_reactors, demo_actor):
    skeleton, reactors = starter_demo_reactors
    out = hand_out(demo_actor, skeleton)[:, 1]
    last = np.flatnonzero(out)[-1]
    after = slice(last + int(1.0 * FPS), len(demo_actor))      # a second after the actor lets go
    for reactor in reactors:
        # palms together while the actor's hand is out (the starter without reach timing: 0.24 / 0.55 m)
        assert hand_distance_out(reactor, demo_actor, skeleton) < 0.05
        gaps = np.linalg.norm(palm_centres(reactor, skeleton)[after] - palm_centres(demo_actor, skeleton)[after, 1:2],
                              axis=-1).min(-1)
        assert gaps.min() > 0.1                                 # and apart again after the release
