import zlib

import numpy as np

from model_core.choreography import handshake_actor
from model_core.normalization import facing_direction
from model_core.preview import ACTOR_RGB, REACTOR_RGB, render_strip
from model_core.skeleton import CMU_REST_OFFSETS_M, rest_positions


def test_handshake_actor_walks_reaches_and_keeps_its_bones():
    pos, skel = handshake_actor(fps=30.0, seconds=6.0)
    assert pos.shape == (180, skel.num_joints, 3) and np.isfinite(pos).all()
    root = pos[:, skel.index("Hips")]
    assert root[60, 2] - root[0, 2] > 0.5          # walked forward (+Z) ...
    assert root[-1, 2] < root[100, 2] - 0.2         # ... and stepped back
    hand = pos[:, skel.index("RightHand")]
    assert hand[90, 2] - root[90, 2] > 0.3 and hand[90, 1] > 1.0   # hand out in front at shake
    rest = rest_positions(skel, CMU_REST_OFFSETS_M)
    bones = [(j, p) for j, p in enumerate(skel.parents) if p >= 0]
    lengths = np.array([[np.linalg.norm(f[j] - f[p]) for j, p in bones] for f in pos])
    rest_len = np.array([np.linalg.norm(rest[j] - rest[p]) for j, p in bones])
    np.testing.assert_allclose(lengths, np.broadcast_to(rest_len, lengths.shape), atol=1e-9)
    assert facing_direction(pos[0], skel)[2] > 0.99
    assert pos[..., 1].min() > -0.02                # nothing far below the floor


def test_render_strip_writes_a_png_with_both_colours(tmp_path):
    pos, skel = handshake_actor(seconds=1.0)
    other = pos.copy()
    other[..., 2] += 1.5
    path = render_strip([(pos, ACTOR_RGB), (other, REACTOR_RGB)], skel, [0, 15, 29], tmp_path / "s.png", panel=100)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (w, h) == (300, 100)
    idat = data[data.index(b"IDAT") + 4:data.index(b"IEND") - 8]
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * 3)[:, 1:].reshape(h, w, 3)
    for colour in (ACTOR_RGB, REACTOR_RGB):
        assert (rows == colour).all(-1).sum() > 50
