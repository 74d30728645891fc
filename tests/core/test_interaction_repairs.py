"""The interaction repairs on motion whose answer is known: the reactor steps aside instead of being
walked through (`repairs.clearance`), faces where it travels fast (`repairs.travel`), and the
cleanup's planted feet point where the pelvis faces (`repairs.gait.toward_facing`)."""
import sys
from pathlib import Path

import numpy as np

from model_core.repairs.clearance import clearance_shift, torso_segments
from model_core.repairs.gait import toward_facing
from model_core.repairs.travel import facing_yaw, travel_turn, turned
from model_core.rig.solve import segment_closest_points
from model_core.skeleton import preset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_sampler import standing_pose  # noqa: E402

SKEL = preset("cmu")
FPS = 30.0


def _walk(velocity, frames=150, start=(0.0, 0.0, 0.0)):
    """The standing pose (facing +z) carried along `velocity` (m/s, floor plane x, z) from `start`."""
    t = np.arange(frames)[:, None] / FPS
    path = np.asarray(start) + t * np.array([velocity[0], 0.0, velocity[1]])
    return standing_pose()[None] + path[:, None]


def _centre_line_gap(reactor, actor):
    on_r, on_a = segment_closest_points(*torso_segments(reactor, SKEL, False), *torso_segments(actor, SKEL, False))
    return np.linalg.norm((on_r - on_a)[:, [0, 2]], axis=-1)


def test_a_reactor_in_the_actors_path_steps_aside_in_time():
    actor = _walk((0.0, 1.2), start=(0.0, 0.0, -3.0))           # walks along +z through the origin
    reactor = _walk((0.0, 0.0), start=(0.05, 0.0, 0.0))          # stands just beside its path
    assert _centre_line_gap(reactor, actor).min() < 0.1           # walked through
    shift = clearance_shift(reactor, actor, SKEL, 0.4, 1.0, FPS, body=False)
    moved = reactor.copy()
    moved[..., [0, 2]] += shift[:, None]
    assert _centre_line_gap(moved, actor).min() >= 0.4 - 1e-3
    np.testing.assert_allclose(shift[:, 1], 0.0, atol=1e-9)     # across the actor's path, not along it
    assert (shift[:, 0] >= -1e-9).all()                          # to the side it already stood on
    assert np.linalg.norm(np.diff(shift, axis=0), axis=-1).max() <= 1.0 / FPS + 1e-9   # at a walk
    assert np.abs(shift[[0, -1]]).max() < 1e-6                    # and back where it was after


def test_a_reactor_far_enough_away_is_left_alone():
    actor = _walk((0.0, 1.2), start=(0.0, 0.0, -3.0))
    reactor = _walk((0.0, 0.0), start=(0.8, 0.0, 0.0))
    np.testing.assert_array_equal(clearance_shift(reactor, actor, SKEL, 0.4, 1.0, FPS, body=False), 0.0)


def test_a_reactor_too_close_to_a_standing_actor_backs_off_straight_away():
    actor = _walk((0.0, 0.0))
    reactor = _walk((0.0, 0.0), start=(0.0, 0.0, 0.2))
    shift = clearance_shift(reactor, actor, SKEL, 0.4, 1.0, FPS, body=False)
    middle = shift[len(shift) // 2]
    np.testing.assert_allclose(middle, [0.0, 0.2], atol=1e-6)    # 0.2 m more along +z: 0.4 apart


def test_a_backpedalling_reactor_turns_to_face_its_travel():
    back = _walk((0.0, -1.2))                                    # faces +z, walks toward -z
    turn = travel_turn(back, SKEL, FPS, 0.7, body=False)
    facing = facing_yaw(turned(back, turn, SKEL.index("Hips")), SKEL, body=False)
    middle = slice(30, -30)
    error = np.degrees(np.abs((facing[middle] - np.pi + np.pi) % (2 * np.pi) - np.pi))
    assert error.max() < 5.0                                     # faces -z, where it goes


def test_forward_walks_and_slow_back_offs_keep_their_facing():
    forward = _walk((0.0, 1.2))
    np.testing.assert_allclose(travel_turn(forward, SKEL, FPS, 0.7, body=False), 0.0, atol=1e-9)
    backing = _walk((0.0, -0.3))                                 # a short step back is real
    np.testing.assert_allclose(travel_turn(backing, SKEL, FPS, 0.7, body=False), 0.0, atol=1e-9)


def test_keyed_frames_are_not_turned():
    back = _walk((0.0, -1.2))
    free = np.ones(len(back))
    free[60:90] = 0.0
    turn = travel_turn(back, SKEL, FPS, 0.7, free, body=False)
    assert np.abs(turn[70:80]).max() < 0.05 and np.abs(turn[30:40]).min() > 3.0


def test_planted_feet_point_where_the_pelvis_faces():
    offsets = np.zeros((10, 2, 3))
    offsets[:, 0] = [0.15, -0.05, 0.0]                           # toe pointing +x (90 degrees out)
    offsets[:, 1] = [0.20, -0.05, 0.0]
    front = np.tile([0.0, 1.0], (10, 1))                          # the body faces +z
    out = toward_facing(offsets, front, 15.0)
    toe = out[:, 0]
    angle = np.degrees(np.arctan2(toe[:, 0], toe[:, 2]))
    np.testing.assert_allclose(angle, 15.0, atol=1e-6)           # turned in to the natural turn-out
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), np.linalg.norm(offsets, axis=-1))
    np.testing.assert_allclose(out[..., 1], offsets[..., 1])     # heights kept
    inside = offsets.copy()
    inside[:, :, 0], inside[:, :, 2] = 0.02, 0.15                # already within the turn-out
    np.testing.assert_allclose(toward_facing(inside, front, 15.0), inside)


def test_a_continued_window_steps_aside_from_where_the_clip_so_far_left_it():
    """A continued window's known frames are final: the step aside starts after them, at the same
    pace, with no jump where they end (even if the actor is already close there)."""
    actor = _walk((0.0, 1.2), start=(0.0, 0.0, -3.0))
    reactor = _walk((0.0, 0.0), start=(0.05, 0.0, 0.0))
    shift = clearance_shift(reactor, actor, SKEL, 0.4, 1.0, FPS, body=False, known=70)
    np.testing.assert_array_equal(shift[:70], 0.0)
    assert np.linalg.norm(np.diff(shift, axis=0), axis=-1).max() <= 1.0 / FPS + 1e-9
    assert np.abs(shift[75:85, 0]).max() > 0.1
