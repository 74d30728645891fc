"""Feet and shoulders through retargeting onto a Character Creator rig (the CLI's BVH path).

A held-out CC walk (cmu_single/bvh/002_02.bvh, `CC_Base_*` joints, an all-zero pose that stacks
every bone along +Y) goes through `python -m model_core generate`'s BVH writer with the starter
at the add-on's defaults; the written BVH, read back through the file's mapping, must keep what
the same run does in model space: planted feet on the actor's floor, the rig's own shoulder
height, the arm directions and a pelvis turned with the shoulders. A model-free check fits the
real CMU take's joints (another skeleton's girdles) onto the CC rig's bones.
"""
from __future__ import annotations

import numpy as np
import pytest

from model_core.research import retarget_quality as rq
from model_core.rig.fit import fit_to_rig

WALK = "002_02.bvh"
SECONDS = 2.4


@pytest.fixture(scope="module")
def walk_file(cmu_single_dir, tmp_path_factory):
    """The held-out CC walk without the converter's T-pose frame, cut to SECONDS."""
    source = cmu_single_dir / "bvh" / WALK
    if not source.exists():
        pytest.skip(f"{source} not found (../shared/data is absent)")
    return rq.trimmed_bvh(source, tmp_path_factory.mktemp("cc") / WALK, SECONDS)


@pytest.fixture(scope="module")
def run(walk_file, starter_model):
    """One run of the CLI's BVH path (seed 0, the add-on's defaults) and its metric rows."""
    out = rq.bvh_run(starter_model, walk_file, seed=0)
    rows = {r.motion: r.metrics for r in rq.run_rows("walk", out, 0)}
    return out, rows["actor on the rig"], rows["model space, seed 0"], rows["rig, seed 0"]


def test_the_written_bvh_lands_on_the_fitted_joints(run):
    """The rig's bones put every mapped joint where the fit asked (before: thighs 4-11 cm off, the
    shoulders 12-15 cm, carried by the zero pose's stacked pelvis and clavicles)."""
    out, *_ = run
    sk = out.skeleton
    body = [j for j in sk.indices(["Hips", "LeftUpLeg", "RightUpLeg", "LeftFoot", "RightFoot", "LeftToeBase",
                                   "RightToeBase", "Spine", "Spine1", "Head", "LeftArm", "RightArm",
                                   "LeftForeArm", "RightForeArm", "LeftHand", "RightHand"])]
    err = np.linalg.norm(out.rig[:, body] - out.fitted[:, body], axis=-1)
    assert np.median(err) < 0.01 and err.max() < 0.03, f"median {np.median(err):.3f} m, max {err.max():.3f} m"


def test_planted_feet_stay_on_the_actors_floor(run):
    """The lowest foot sits on the actor's floor on the same rig (before: +5.5 cm) and feet are
    planted about as often as in model space (before: 71% against 94%)."""
    _, actor, model, rig = run
    limit = max(100 * rq.FLOOR_TOLERANCE, rq.FLOOR_ACTOR_FACTOR * actor["floor"])
    assert -100 * rq.FLOOR_TOLERANCE <= rig["floor"] <= limit, (rig["floor"], limit)
    assert rig["contact"] >= rq.CONTACT_FACTOR * model["contact"], (rig["contact"], model["contact"])


def test_shoulders_keep_the_rigs_girdle(run):
    """The head stays above the shoulders as on the actor's rig (before: 1.3 cm against 14 cm, the
    clavicles shrugged to head height) and the arms point where the model's do."""
    _, actor, _model, rig = run
    assert rig["head"] >= rq.HEAD_FACTOR * actor["head"], (rig["head"], actor["head"])
    assert rig["arm_median"] <= rq.ARM_DEGREES and rig["arm_p95"] <= 2 * rq.ARM_DEGREES, rig


def test_the_pelvis_turns_with_the_shoulders(run):
    """The hip line and the shoulder line stay within a real body's turn of each other (before: 73
    degrees, the model's own narrow and crossing shoulder line taken as the chest's)."""
    _, actor, _model, rig = run
    assert rq.YAW_RANGE[0] <= rig["yaw"] <= rq.YAW_RANGE[1], (rig["yaw"], actor["yaw"])


def test_another_skeletons_motion_fits_the_cc_girdles(cmu_pair_dir, walk_file):
    """Real CMU mocap (hips 10 cm below the root joint, clavicles from the chest) fitted onto the CC
    rig's bones keeps the CC hip and shoulder widths and shoulder height, and its ankles' paths."""
    from model_core.cli import generate
    from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
    from model_core.skeleton import preset

    sk = preset("cmu")
    cmu = joint_positions_for(sk, read_bvh(cmu_pair_dir / "a.bvh"), CMU_UNIT_M)[1:]
    rest = generate.read_clip(walk_file, None, "actor", skeleton=sk, report=False).pick(sk)[0]
    fitted = fit_to_rig(cmu, rest, sk)
    width = lambda x, a, b: np.linalg.norm(x[..., sk.index(a), :] - x[..., sk.index(b), :], axis=-1)  # noqa: E731
    for a, b in (("LeftUpLeg", "RightUpLeg"), ("LeftArm", "RightArm")):
        assert np.abs(width(fitted, a, b) - width(rest, a, b)).max() < 0.005, (a, b)
    drop = lambda x: x[..., sk.index("Spine1"), 1] - x[..., [sk.index("LeftArm"), sk.index("RightArm")], 1].mean(-1)  # noqa: E731
    assert abs(np.median(drop(fitted)) - drop(rest)) < 0.03, (np.median(drop(fitted)), drop(rest))
    for ankle in ("LeftFoot", "RightFoot"):
        j = sk.index(ankle)
        slide = np.linalg.norm((fitted[:, j] - cmu[:, j])[:, [0, 2]], axis=-1)
        assert np.median(slide) < 0.01, (ankle, np.median(slide))
