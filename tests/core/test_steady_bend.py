"""A reaching elbow's bend plane turns over a few frames where the model's own bend crosses the
shoulder-target line (`rig.solve.steady_bend`), instead of flipping in one (a demo elbow swung
188 mm in a frame when the offered-hands cleanup took the raw bend as its pole)."""
import numpy as np

from model_core.rig.solve import steady_bend, two_bone_ik


def test_a_bend_crossing_the_line_turns_instead_of_flipping():
    n = 30
    shoulder = np.zeros((n, 3))
    target = np.tile([0.0, 0.0, 0.45], (n, 1))
    # the model's elbow passes through the shoulder-target line from one side to the other
    side = np.linspace(0.08, -0.08, n)
    elbow = np.stack([side, np.zeros(n), np.full(n, 0.2)], -1)
    raw_pole = elbow - 0.5 * (shoulder + target)
    steps = lambda e: np.linalg.norm(np.diff(e, axis=0), axis=-1).max()
    flipped, _ = two_bone_ik(shoulder, elbow, target, target, 0.28, 0.26, pole=raw_pole)
    steady, wrist = two_bone_ik(shoulder, elbow, target, target, 0.28, 0.26,
                                pole=steady_bend(shoulder, target, raw_pole, 3.0, np.array([0.0, -1.0, 0.0])))
    assert steps(flipped) > 0.15                          # the raw pole flips the elbow within a frame
    assert steps(steady) < 0.06                           # ... the steady one turns it
    np.testing.assert_allclose(wrist, target, atol=1e-9)  # the wrist still reaches


def test_a_clear_bend_keeps_its_side():
    n = 10
    shoulder, target = np.zeros((n, 3)), np.tile([0.0, 0.0, 0.45], (n, 1))
    bend = np.tile([0.0, 0.2, 0.0], (n, 1))               # an elbow held up, against the default down
    out = steady_bend(shoulder, target, bend, 2.0, np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(out, np.tile([0.0, 1.0, 0.0], (n, 1)), atol=1e-9)
