"""The CMU two-person take the tables measure against: its actor (a.bvh) and real reactor (b.bvh)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..skeleton import Skeleton

CMU_TAKE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "cmu_pairs" / "18_01-19_01"


def cmu_pair(skeleton: Skeleton, fps: float, take: Path = CMU_TAKE) -> tuple[np.ndarray, np.ndarray]:
    """(actor, reactor) of the CMU take at `fps`, calibration frame dropped."""
    from ..motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
    from ..motion.resample import resample

    out = []
    for name in ("a.bvh", "b.bvh"):
        path = Path(take) / name
        if not path.exists():
            raise FileNotFoundError(f"CMU take file {path} not found (../shared/data is absent)")
        motion = read_bvh(path)
        pos = joint_positions_for(skeleton, motion, CMU_UNIT_M)[1:]
        out.append(resample(pos, round(motion.fps), fps))
    n = min(len(out[0]), len(out[1]))
    return out[0][:n], out[1][:n]
