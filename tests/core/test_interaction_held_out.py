"""The product's defaults beside held-out actors (issue thresholds, loose for CPU noise): the reactor
is not walked through, travels forward when it moves fast, plants its feet under its pelvis and
stands calm beside an actor who stands. Each check failed before the interaction repairs."""
import numpy as np
import pytest
import torch

from model_core.research import interaction_quality as iq

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model(starter_model):
    return starter_model


def _rows(model, cmu_single_dir, trials, still_from=None, mirrored=False, seed=0):
    clips = iq.held_out_clips(model.skeleton, float(model.fps), seconds=6.0, solo_root=cmu_single_dir,
                              trials=trials, still_from=still_from, with_variants=mirrored, demo=False,
                              take=cmu_single_dir / "no pair here")
    if mirrored:
        clips = [c for c in clips if "mirrored" in c.name]
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return [r for r in iq.interaction_report(model, clips, seeds=(seed,), file=None) if r.motion == f"seed {seed}"]
    finally:
        torch.set_num_threads(before)


def test_beside_a_mirrored_run_the_reactor_steps_aside_and_runs_forward(model, cmu_single_dir):
    (row,) = _rows(model, cmu_single_dir, (("run", "2_3"),), mirrored=True)
    m = row.metrics
    # capsule clearance + both radii = the torso centre lines' distance (issue: >= 0.30 m; before: 0.25)
    assert m["clearance"] + 2 * iq.TORSO_RADIUS >= 0.30, m
    assert m["backwards"] <= 0.25, m          # before: every fast frame went backwards
    # the reactor turns round on the spot as the runner passes: its planted feet pivot with the
    # pelvis (`gait.PIVOT_DEGREES`); held fixed until the next step they were 29 degrees off
    assert m["toe_yaw"] <= 25.0, m


def test_beside_a_walk_the_feet_point_where_the_pelvis_faces(model, cmu_single_dir):
    (row,) = _rows(model, cmu_single_dir, (("walk", "2_2"),))
    assert row.metrics["toe_yaw"] <= 25.0, row.metrics   # real walkers 5-10; before: 35
    assert row.metrics["backwards"] <= 0.25, row.metrics


def test_beside_a_brisk_walk_a_twisting_pelvis_keeps_the_planted_toes_in_line(model, cmu_single_dir):
    (row,) = _rows(model, cmu_single_dir, (("brisk walk", "7_12"),), seed=1)
    assert row.metrics["toe_yaw"] <= 25.0, row.metrics   # real walkers 5-10; without the steady pelvis: 32


def test_beside_a_still_actor_the_reactor_stands(model, cmu_single_dir):
    rows = _rows(model, cmu_single_dir, (), still_from="2_8")
    (row,) = [r for r in rows if r.clip.startswith("still")]
    assert row.metrics["idle_speed"] <= 0.10, row.metrics   # before: 0.28 m/s
