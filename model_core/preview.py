"""A picture a person can look at: a strip of stick-figure frames of actor and reactor (PNG).

Pure numpy rasterization and a minimal PNG writer (zlib), so it works anywhere, headless.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from .skeleton import Skeleton

ACTOR_RGB = (214, 69, 65)
REACTOR_RGB = (52, 114, 219)


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as PNG."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path


def _draw_line(img: np.ndarray, a: np.ndarray, b: np.ndarray, color, radius: int) -> None:
    n = int(max(abs(b - a).max(), 1)) * 2
    pts = a[None] + (b - a)[None] * np.linspace(0, 1, n)[:, None]
    h, w, _ = img.shape
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx * dx + dy * dy > radius * radius:
                continue
            xs = np.clip(np.round(pts[:, 0] + dx).astype(int), 0, w - 1)
            ys = np.clip(np.round(pts[:, 1] + dy).astype(int), 0, h - 1)
            img[ys, xs] = color


def render_strip(people: list[tuple[np.ndarray, tuple[int, int, int]]], skeleton: Skeleton,
                 frames: list[int], path: str | Path, panel: int = 220, view: str = "side") -> Path:
    """Draw each (positions (F, J, 3) model space, colour) person at the chosen frames.

    view 'side' looks along +X (forward/backward is left/right in the picture), 'front'
    along the +Z axis. All panels share one scale so motion between frames is visible.
    """
    axis = 2 if view == "side" else 0
    stacked = np.concatenate([p[frames] for p, _ in people], axis=0)
    lo = np.array([stacked[..., axis].min(), stacked[..., 1].min()])
    hi = np.array([stacked[..., axis].max(), stacked[..., 1].max()])
    span = max((hi - lo).max(), 1e-6)
    margin = 0.08 * panel
    scale = (panel - 2 * margin) / span
    img = np.full((panel, panel * len(frames), 3), 250, dtype=np.uint8)
    ground_y = panel - margin - (0.0 - lo[1]) * scale
    for k, f in enumerate(frames):
        x0 = k * panel
        img[:, x0:x0 + 1] = 200
        gy = int(np.clip(ground_y, 0, panel - 1))
        img[gy, x0:x0 + panel] = 170
        for positions, color in people:
            pose = positions[f]
            uv = np.stack([x0 + margin + (pose[:, axis] - lo[0]) * scale,
                           panel - margin - (pose[:, 1] - lo[1]) * scale], axis=-1)
            for j, p in enumerate(skeleton.parents):
                if p >= 0:
                    _draw_line(img, uv[p], uv[j], color, 2)
    return write_png(path, img)
