import numpy as np

from model_core.motion.resample import frame_times, resample, resample_constraints


def test_frame_times_stop_inside_or_cover_the_clip():
    np.testing.assert_allclose(frame_times(10, 120, 30), [0, 4, 8])
    np.testing.assert_allclose(frame_times(10, 120, 30, cover=True), [0, 4, 8, 9])
    assert resample(np.arange(10.0), 120, 30).tolist() == [0, 4, 8]


def test_pins_interpolate_and_keys_move_whole_to_the_nearest_frame():
    n, j = 13, 2
    mask = np.zeros((n, j), dtype=bool)
    pos = np.zeros((n, j, 3))
    pos[:, :, 0] = np.arange(n)[:, None]             # x = source frame number
    mask[:, 0] = True                                  # joint 0 pinned everywhere
    mask[5, :] = True                                  # a key at source frame 5 (all joints)
    pos[5, 0, 1] = 7.0                                 # the key's own joint-0 target differs
    m, p = resample_constraints(mask, pos, 60, 30)     # target frame k = source 2k
    assert m[:, 0].all() and m[:, 1].tolist() == [False, False, True] + [False] * 4
    np.testing.assert_allclose(p[[0, 1, 3, 6], 0, 0], [0, 2, 6, 12])   # pins: interpolated / exact
    np.testing.assert_allclose(p[2, :, 0], 5.0)       # frame 5 -> target 2 (round(2.5)), whole pose
    assert p[2, 0, 1] == 7.0                           # the key wins over the pin there
