"""Shared fixtures: the real data in ../shared/data, skipped with a reason when absent."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
CMU_PAIR = SHARED_DATA / "cmu_pairs" / "18_01-19_01"
SOMOF = SHARED_DATA / "somof_3dpw" / "test_in.json"


@pytest.fixture(scope="session")
def cmu_pair_dir() -> Path:
    """The real CMU two-person take (18_01 + 19_01)."""
    if not (CMU_PAIR / "a.bvh").exists():
        pytest.skip(f"real CMU pair not found at {CMU_PAIR} (../shared/data is absent in a fresh clone)")
    return CMU_PAIR


@pytest.fixture(scope="session")
def somof_json() -> Path:
    """The 3DPW SoMoF windows."""
    if not SOMOF.exists():
        pytest.skip(f"3DPW SoMoF file not found at {SOMOF} (../shared/data is absent)")
    return SOMOF


CMU_SINGLE = SHARED_DATA / "cmu_single"


@pytest.fixture(scope="session")
def cmu_single_dir() -> Path:
    """The CMU single-person trials (CC BVH plus subject 02's ASF/AMC)."""
    if not (CMU_SINGLE / "asfamc" / "02" / "02.asf").exists() or not any((CMU_SINGLE / "bvh").glob("*.bvh")):
        pytest.skip(f"CMU single-person trials not found at {CMU_SINGLE} (../shared/data is absent)")
    return CMU_SINGLE


@pytest.fixture(scope="session")
def starter_model():
    """The bundled starter checkpoint, loaded once for the session."""
    from model_core.checkpoint import load_checkpoint
    from model_core.settings import STARTER

    if not STARTER.exists():
        pytest.skip(f"the starter checkpoint {STARTER} is absent")
    return load_checkpoint(STARTER)
