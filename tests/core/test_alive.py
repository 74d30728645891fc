"""The cleaned reactor keeps its life: its mean joint acceleration beside a real held-out actor is
within 0.6-1.5x the real motion's (the CMU pair's real partner; the swordsman himself), the
interaction table's "accel / real". Failed before the smoothing kept the motion slower than
`CleanupConfig.smooth_keep_hz` (0.53-0.60 beside the sword, 0.56-0.59 beside the CMU pair)."""

import pytest
import torch

from model_core.research import interaction_quality as iq

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model(starter_model):
    return starter_model


def _ratios(model, clip) -> list[float]:
    """accel / real of the add-on's default reactor beside `clip`, seeds 0 and 1."""
    from model_core.settings import GenerationSettings

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rows = iq.interaction_report(model, [clip], seeds=(0, 1), settings=GenerationSettings(), file=None)
    finally:
        torch.set_num_threads(before)
    return [r.metrics["accel_ratio"] for r in rows if r.motion.startswith("seed")]


def test_beside_the_cmu_pair_the_reactor_moves_like_the_real_partner(model, cmu_pair_dir):
    from model_core.research.quality import cmu_pair

    actor, partner = cmu_pair(model.skeleton, float(model.fps), cmu_pair_dir)
    frames = int(round(6.0 * model.fps))
    clip = iq.Clip("CMU pair a.bvh", actor[:frames], float(model.fps), partner=partner[:frames])
    ratios = _ratios(model, clip)
    assert all(0.6 <= r <= 1.5 for r in ratios), ratios


def test_beside_a_swordsman_the_reactor_moves_like_him(model, cmu_single_dir):
    (clip,) = iq.held_out_clips(model.skeleton, float(model.fps), seconds=6.0, solo_root=cmu_single_dir,
                                trials=(("sword", "2_8"),), still_from=None, with_variants=False, demo=False,
                                take=cmu_single_dir / "no pair here")
    ratios = _ratios(model, clip)
    assert all(0.6 <= r <= 1.5 for r in ratios), ratios
