import dataclasses

import numpy as np
import pytest
import torch

from model_core.config import ConfigError, load_config
from model_core.model import ReMoS
from model_core.repairs import attached_repairs
from model_core.sampler import Constraints, ReactionSampler, spatial_guidance, window_starts
from model_core.skeleton import preset

SKEL = preset("cmu")


def standing_pose(offset=(0.0, 0.0, 0.0), facing=1.0):
    """A crude upright pose in model space from the skeleton tree (good enough to normalize)."""
    pos = np.zeros((SKEL.num_joints, 3))
    for j, name in enumerate(SKEL.joint_names):
        p = SKEL.parents[j]
        if p < 0:
            pos[j] = (0, 1.0, 0)
            continue
        step = np.array([0.0, 0.1, 0.0])
        if "Left" in name or name.startswith("L"):
            step = np.array([0.08, -0.1 if "Leg" in name or "Foot" in name or "Toe" in name or "Hip" in name else 0.0, 0.0])
        if "Right" in name or name.startswith("R"):
            step = np.array([-0.08, -0.1 if "Leg" in name or "Foot" in name or "Toe" in name or "Hip" in name else 0.0, 0.0])
        pos[j] = pos[p] + step * np.array([facing, 1, 1])
    return pos + np.asarray(offset)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ReMoS.from_config(load_config("cpu"), SKEL, window=16)


@pytest.fixture(scope="module")
def actor():
    rng = np.random.default_rng(0)
    base = standing_pose()
    return base[None] + 0.02 * rng.normal(size=(40, SKEL.num_joints, 3))


def sampler(model, **over):
    """The sampler as the pipeline builds it: the config's repairs attached."""
    cfg = dataclasses.replace(model.config.sampler, steps=8, **over)
    return ReactionSampler(model, cfg, device="cpu", repairs=attached_repairs(cfg, model.config.cleanup))


def test_pins_and_keyframes_are_met_in_world_space(model, actor):
    rng = np.random.default_rng(1)
    targets = standing_pose(offset=(0.0, 0.0, 1.0))[None] + 0.05 * rng.normal(size=(40, SKEL.num_joints, 3))
    pins = Constraints.pins([SKEL.index("LeftHand"), SKEL.index("RightHandIndex1End")], targets)
    keys = Constraints.keyframes([0, 17, 39], targets)
    both = pins.merged(keys)
    out = sampler(model).run(actor, both, variations=2, seed=3).run_to_end()
    err = np.linalg.norm(out[:, both.mask] - targets[both.mask], axis=-1)
    assert err.max() < 1e-4, err.max()
    free = ~both.mask
    assert np.linalg.norm(out[:, free] - targets[free], axis=-1).mean() > 1e-2  # the rest is generated


def test_long_clip_windows_cover_it_without_seams(model, actor):
    assert window_starts(40, 16, 4) == [0, 12, 24]
    assert window_starts(10, 16, 4) == [0]
    run = sampler(model).run(actor, seed=0)
    out = run.run_to_end()
    assert out.shape == (1, 40, SKEL.num_joints, 3) and np.isfinite(out).all()
    assert len(run.starts) > 2
    # windows are cross-faded in world space: steps at the window boundaries are no larger
    # than the steps inside the windows
    steps = np.linalg.norm(np.diff(out[0], axis=0), axis=-1).max(-1)
    ends = [s - run.pad for s in run.starts[1:]] + [s + model.window - run.pad for s in run.starts[:-1]]
    seam = max(steps[e - 1] for e in ends if 0 < e < 40)
    assert seam < 3 * np.median(steps), (seam, np.median(steps))


def test_short_clips_work(model, actor):
    out = sampler(model).run(actor[:5], seed=0).run_to_end()
    assert out.shape == (1, 5, SKEL.num_joints, 3)


def test_same_seed_same_output_and_variations_are_reusable_seeds(model, actor):
    s = sampler(model)
    a = s.run(actor[:16], variations=3, seed=10).run_to_end()
    b = s.run(actor[:16], variations=3, seed=10).run_to_end()
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[0] - a[1]).mean() > 1e-3
    single = s.run(actor[:16], variations=1, seed=11).run_to_end()
    np.testing.assert_allclose(single[0], a[1], atol=1e-4)


def test_progress_counts_steps_and_can_stop_anywhere(model, actor):
    run = sampler(model).run(actor[:8], seed=0)
    assert len(run.starts) == 1 and run.total == 16   # one window: 8 body + 8 hand steps
    seen = [next(run) for _ in range(5)]
    assert [p.step for p in seen] == [1, 2, 3, 4, 5] and seen[0].stage == "body"
    run.close()
    assert run.result is None
    full = list(sampler(model).run(actor[:8], seed=0))
    assert full[-1].step == full[-1].total == 16 and full[-1].stage == "hand"
    windowed = sampler(model, window_batch=1).run(actor, seed=0)
    steps = [p.step for p in windowed]           # one Progress per network call of one window
    assert steps == list(range(1, windowed.total + 1)) and windowed.total == len(windowed.starts) * 16


def test_ddpm_runs_every_step(model, actor):
    s = sampler(model, method="ddpm")
    assert s.steps_per_stage() == 500


def test_spatial_guidance_lowers_the_arm_distance():
    skel = SKEL
    actor = torch.as_tensor(standing_pose(), dtype=torch.float32)[None, None].repeat(1, 4, 1, 1)
    reactor = torch.as_tensor(standing_pose(offset=(0.0, 0.0, 0.5), facing=-1.0), dtype=torch.float32)[None, None].repeat(1, 4, 1, 1)
    arms = torch.as_tensor(skel.arms_in_body)
    body = torch.as_tensor(skel.body_indices)
    a, r = actor[:, :, body], reactor[:, :, body]

    def arm_distance(x):
        return torch.cdist(x[:, :, arms.flatten()], a[:, :, arms.flatten()]).min(-1).values.mean()

    guided = spatial_guidance(r, a, skel, strength=0.1, threshold=1.0)
    assert arm_distance(guided) < arm_distance(r) - 1e-3
    untouched = spatial_guidance(r, a, skel, strength=0.1, threshold=1e-3)   # no interaction
    torch.testing.assert_close(untouched, r)


def test_guidance_in_the_sampler_lowers_the_arm_distance(model, actor):
    arms = SKEL.indices(SKEL.left_arm + SKEL.right_arm)

    def arm_dist(out):
        return np.linalg.norm(out[0][:, arms][:, :, None] - actor[:16][:, arms][:, None], axis=-1).min(-1).mean()

    plain = sampler(model, guidance=0.0, contact_threshold=10.0).run(actor[:16], seed=4).run_to_end()
    guided = sampler(model, guidance=0.2, contact_threshold=10.0).run(actor[:16], seed=4).run_to_end()
    assert arm_dist(guided) < arm_dist(plain)


def test_bad_inputs_say_what_is_wrong(model, actor):
    s = sampler(model)
    with pytest.raises(ValueError, match="shape"):
        s.run(actor[:, :10])
    bad = actor.copy()
    bad[3, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        s.run(bad)
    c = Constraints.pins([0], np.zeros((50, SKEL.num_joints, 3)))
    with pytest.raises(ValueError, match="inside the clip"):
        s.run(actor, c)
    with pytest.raises(ValueError, match="variations"):
        s.run(actor, variations=0)
    with pytest.raises(ValueError, match="unknown device"):
        ReactionSampler(model, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            ReactionSampler(model, device="cuda")


def test_window_batch_bounds_memory_without_changing_the_result(model, actor):
    """Long clips run `window_batch` windows per network call; the result does not depend on it."""
    whole = sampler(model).run(actor, variations=2, seed=5).run_to_end()
    pieces = sampler(model, window_batch=1).run(actor, variations=2, seed=5).run_to_end()
    np.testing.assert_allclose(pieces, whole, atol=1e-4)


@pytest.fixture(scope="module")
def root_relative_model():
    torch.manual_seed(0)
    cfg = load_config("cpu")
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, root_relative=True))
    m = ReMoS.from_config(cfg, SKEL, window=16)
    from model_core.normalization import Stats, root_relative
    rng = np.random.default_rng(2)
    bodies = np.stack([standing_pose(offset=rng.uniform(-1, 1, 3) * (1, 0, 1))[SKEL.body_indices]
                       + 0.05 * rng.normal(size=(SKEL.num_body, 3)) for _ in range(64)])
    m.set_stats(Stats.fit(root_relative(bodies, SKEL.body_root)), None)
    return m, bodies


def test_root_relative_layout_is_an_exact_inverse_and_scales_the_pose_on_its_own(root_relative_model):
    m, bodies = root_relative_model
    x = torch.as_tensor(bodies[:8], dtype=torch.float32)
    std = m.standardize("body", x)
    assert torch.allclose(m.unstandardize("body", std), x, atol=1e-5)
    # where the person stands moves only the root's coordinates, not the pose's
    moved = x + torch.tensor([0.7, 0.0, -0.4])
    diff = (m.standardize("body", moved) - std).abs().amax(dim=(0, 2))
    assert diff[SKEL.body_root] > 0.1 and float(diff[1:].max()) < 1e-5
    # the feet's statistics describe the pose (small), not the placement (~0.6 m)
    foot = SKEL.body_names.index("LeftFoot")
    assert float(m.body_std[foot, 0]) < 0.2 < float(m.body_std[SKEL.body_root, 0])


def test_window_feet_layout_is_an_exact_inverse_and_holds_a_planted_foot_constant():
    """model.window_feet: a foot planted while the root walks is one constant track in the
    network's layout (root-relative it is the root's track reversed); nothing is lost."""
    torch.manual_seed(0)
    cfg = load_config("cpu")
    layouts = {}
    for feet in (False, True):
        c = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, root_relative=True, window_feet=feet))
        layouts[feet] = ReMoS.from_config(c, SKEL, window=16)
    walk = np.repeat(standing_pose()[SKEL.body_indices][None], 16, axis=0)
    walk[:, :, 0] += np.linspace(0.0, 0.6, 16)[:, None]         # the body moves 0.6 m along x ...
    foot = SKEL.body_names.index("LeftFoot")
    walk[:, foot] = walk[0, foot]                                # ... over a planted left foot
    x = torch.as_tensor(walk[None], dtype=torch.float32)
    for m in layouts.values():
        assert torch.allclose(m.unstandardize("body", m.standardize("body", x)), x, atol=1e-5)
    track = {feet: m.network_layout("body", x)[0, :, foot] for feet, m in layouts.items()}
    assert float(track[True].std(dim=0).max()) < 1e-6
    assert float(track[False][:, 0].max() - track[False][:, 0].min()) > 0.55
    # heights stay floor-relative; the other joints keep their offsets from the root
    assert torch.allclose(track[True][:, 1], x[0, :, foot, 1])
    hand = SKEL.body_names.index("LeftHand")
    assert torch.equal(layouts[True].network_layout("body", x)[..., hand, :],
                       layouts[False].network_layout("body", x)[..., hand, :])


def test_foot_velocity_layout_is_an_exact_inverse_and_makes_a_planted_foot_zero():
    """model.foot_velocity: a planted foot's floor-plane coordinates are zero steps (frame 0 holds
    the scaled window-mean position); the layout round-trips; heights and other joints unchanged."""
    cfg = load_config("cpu")
    base = dataclasses.replace(cfg.model, root_relative=True, window_feet=True)
    m = ReMoS.from_config(dataclasses.replace(cfg, model=dataclasses.replace(base, foot_velocity=True)), SKEL, window=16)
    plain = ReMoS.from_config(dataclasses.replace(cfg, model=base), SKEL, window=16)
    rng = np.random.default_rng(0)
    walk = np.repeat(standing_pose()[SKEL.body_indices][None], 16, axis=0) + 0.02 * rng.normal(size=(16, SKEL.num_body, 3))
    walk[:, :, 0] += np.linspace(0.0, 0.6, 16)[:, None]
    foot, swing = SKEL.body_names.index("LeftFoot"), SKEL.body_names.index("RightFoot")
    walk[:, foot] = walk[0, foot]                                # planted while the body moves 0.6 m
    x = torch.as_tensor(walk[None], dtype=torch.float32)
    assert torch.allclose(m.unstandardize("body", m.standardize("body", x)), x, atol=1e-5)
    ours, theirs = m.network_layout("body", x)[0], plain.network_layout("body", x)[0]
    assert float(ours[1:, foot, [0, 2]].abs().max()) < 1e-6
    assert torch.allclose(ours[0, foot, [0, 2]], 0.1 * theirs[:, foot, [0, 2]].mean(dim=0))
    assert torch.allclose(ours[1:, swing, 0], theirs[1:, swing, 0] - theirs[:-1, swing, 0])
    assert torch.equal(ours[:, foot, 1], theirs[:, foot, 1])
    others = [j for j in range(SKEL.num_body) if j not in set(SKEL.feet_in_body.tolist())]
    assert torch.equal(ours[:, others], theirs[:, others])
    from model_core.normalization import foot_velocity, from_foot_velocity
    feet = SKEL.feet_in_body.tolist()
    layout = plain.network_layout("body", x).numpy()
    assert np.allclose(from_foot_velocity(foot_velocity(layout, feet), feet), layout, atol=1e-6)
    assert np.allclose(foot_velocity(layout, feet), ours.numpy()[None], atol=1e-6)
    with pytest.raises(ConfigError, match="foot_velocity needs model.window_feet"):
        dataclasses.replace(cfg.model, root_relative=True, foot_velocity=True)


def test_window_feet_needs_the_root_relative_layout():
    cfg = load_config("cpu")
    with pytest.raises(ConfigError, match="window_feet needs model.root_relative"):
        dataclasses.replace(cfg.model, root_relative=False, window_feet=True)


def test_root_relative_model_meets_pins_and_keys_exactly(root_relative_model, actor):
    m, _ = root_relative_model
    rng = np.random.default_rng(1)
    targets = standing_pose(offset=(0.0, 0.0, 1.0))[None] + 0.05 * rng.normal(size=(40, SKEL.num_joints, 3))
    both = Constraints.pins([SKEL.index("LeftHand")], targets).merged(Constraints.keyframes([0, 17, 39], targets))
    out = sampler(m).run(actor, both, variations=2, seed=3).run_to_end()
    assert np.linalg.norm(out[:, both.mask] - targets[both.mask], axis=-1).max() < 1e-4
    free = ~both.mask
    assert np.linalg.norm(out[:, free] - targets[free], axis=-1).mean() > 1e-2  # the rest is generated


def _walking_actor(frames=120):
    """A body that walks along x at 1.3 m/s (30 fps) and turns slowly: every window's frame differs."""
    t = np.arange(frames) / 30.0
    clip = np.repeat(standing_pose()[None], frames, axis=0)
    clip[:, :, 0] += 1.3 * t[:, None]
    clip[:, :, 2] += 0.3 * np.sin(t)[:, None]
    return clip


class _Fused:
    """A walking actor's windows whose fuse bounds the root's pace (`repairs.pace.bound_fused_root`)
    at `relocation_step` m/frame, measured over `pace_span` frames each side (None: unbounded)."""

    def __init__(self, actor, relocation_step, pace_span=0):
        from model_core.sampler import ClipWindows
        self.windows = ClipWindows(actor, SKEL, 24, 16, origin="first_frame_ground")
        self.step, self.span, self.starts = relocation_step, pace_span, self.windows.starts

    def __len__(self):
        return len(self.windows)

    def split(self, world, own):
        return self.windows.split(world, own)

    def fuse(self, x, root):
        from model_core.repairs.pace import bound_fused_root
        fused = self.windows.fuse(x)
        if self.step is None:
            return fused
        return bound_fused_root(self.windows, x, fused, root, self.step, self.span, None)


_windows = _Fused


def test_root_speed_bound_changes_nothing_where_the_windows_agree():
    """Windows that all predict one world motion fuse to it, bounded or not."""
    actor = _walking_actor()
    reactor = actor[None, :, SKEL.body_indices] + np.array([0.0, 0.0, 1.0])
    reactor[..., 0] += 0.2 * np.sin(np.arange(len(actor)) / 4.0)[None, :, None]   # it sways too
    plain, bounded = _windows(actor, None), _windows(actor, 0.5 / 30)
    x = plain.split(reactor, np.zeros((1, len(plain), 24, SKEL.num_body, 3)))
    np.testing.assert_allclose(plain.fuse(x, root=SKEL.body_root), reactor, atol=1e-9)
    np.testing.assert_allclose(bounded.fuse(x, root=SKEL.body_root), reactor, atol=1e-9)


def test_root_speed_bound_walks_the_reactor_between_disagreeing_windows():
    """The windows before the middle of the clip put a standing reactor at one spot, those after
    it 1 m away (as windows placed the starter's reactor before and after the ping-pong actor
    turned back): the cross-fade carries it across within one overlap at 2.8 m/s, though no
    window moves it; bounded, it walks over at the relocation pace and then stands where the
    later windows put it."""
    actor = _walking_actor(160)
    pace = 0.5 / 30                                              # m/frame
    plain, bounded = _windows(actor, None), _windows(actor, pace)
    x = np.zeros((1, len(plain), 24, SKEL.num_body, 3))
    for i, s0 in enumerate(plain.starts):
        spot = standing_pose()[SKEL.body_indices] + [0.0 if s0 + 12 < 80 else 1.0, 0.0, 1.0]
        x[:, i] = plain.split(np.broadcast_to(spot, (1, len(actor)) + spot.shape), x)[:, i]
    root = SKEL.body_root

    def root_steps(clip):
        return np.linalg.norm(np.diff(clip[0, :, root][:, [0, 2]], axis=0), axis=-1)

    faded, walked = plain.fuse(x, root=root), bounded.fuse(x, root=root)
    assert root_steps(faded).max() > 0.08
    assert root_steps(walked).max() <= pace + 1e-9
    # it leaves the first spot no earlier than the cross-fade does and reaches the second
    for frame in (0, -1):
        np.testing.assert_allclose(walked[0, frame, root], faded[0, frame, root], atol=1e-9)
    np.testing.assert_allclose(walked[..., 1], faded[..., 1])    # heights are faded as before
    # the pose is moved as a whole
    np.testing.assert_allclose(walked - walked[:, :, root:root + 1], faded - faded[:, :, root:root + 1],
                               atol=1e-9)


def test_root_speed_bound_lets_the_windows_own_pace_through():
    """Where the windows move the reactor faster than the relocation pace, the bound is their
    pace: windows that each walk it 1.3 m/s, but from spots 0.3 m apart, still walk it at 1.3 m/s."""
    actor = _walking_actor(160)
    plain, bounded = _windows(actor, None), _windows(actor, 0.5 / 30)
    walk = np.arange(len(actor)) * 1.3 / 30
    x = np.zeros((1, len(plain), 24, SKEL.num_body, 3))
    for i, s0 in enumerate(plain.starts):
        path = standing_pose()[SKEL.body_indices][None] + np.stack([walk + 0.3 * (i % 2), 0 * walk, 1 + 0 * walk], -1)[:, None]
        x[:, i] = plain.split(path[None], x)[:, i]
    root = SKEL.body_root
    steps = np.linalg.norm(np.diff(bounded.fuse(x, root=root)[0, :, root][:, [0, 2]], axis=0), axis=-1)
    faded = np.linalg.norm(np.diff(plain.fuse(x, root=root)[0, :, root][:, [0, 2]], axis=0), axis=-1)
    assert faded.max() > 1.5 * 1.3 / 30                          # the fade zigzags between the spots
    assert steps.max() <= 1.3 / 30 + 1e-9 and np.median(steps) > 0.95 * 1.3 / 30


def test_root_speed_bound_does_not_take_a_jittering_root_for_a_walking_one():
    """Windows that stand the reactor still, shaking 3 cm from frame to frame in place, and
    disagree on its spot (1 m apart before and after frame 80): measured over one frame their
    pace is 0.9 m/s and the cross-fade relocates it that fast; measured over 3 frames each side
    (what the sampler uses at 30 fps) they hardly move it, and it walks over at the relocation pace."""
    actor = _walking_actor(160)
    pace = 0.5 / 30
    plain = _windows(actor, None)
    shake = 0.015 * (-1.0) ** np.arange(len(actor))
    x = np.zeros((1, len(plain), 24, SKEL.num_body, 3))
    for i, s0 in enumerate(plain.starts):
        side = np.full(len(actor), 0.0 if s0 + 12 < 80 else 1.0) + shake
        path = standing_pose()[SKEL.body_indices][None] + np.stack([side, 0 * side, 1 + 0 * side], -1)[:, None]
        x[:, i] = plain.split(path[None], x)[:, i]
    root = SKEL.body_root

    def fastest(span):
        fused = _windows(actor, pace, span).fuse(x, root=root)[0, :, root]
        return np.linalg.norm(np.diff(fused[:, [0, 2]], axis=0), axis=-1).max()

    assert fastest(0) > 1.5 * pace
    assert fastest(3) <= pace + 1e-9


def test_root_speed_bound_takes_the_windows_mean_pace_not_one_striding_window():
    """The windows before frame 80 stand the reactor at one spot, those after it 1 m away, and
    the one window in between strides across at 1.3 m/s. The fused reactor walks over at the
    pace the windows covering each frame move it on average (weighted as in the cross-fade),
    not at the lone window's stride, which a fastest-window bound let the cross-fade reach."""
    actor = _walking_actor(160)
    pace = 0.5 / 30
    plain, bounded = _windows(actor, None), _windows(actor, pace)
    x = np.zeros((1, len(plain), 24, SKEL.num_body, 3))
    middle = min(range(len(plain)), key=lambda i: abs(plain.starts[i] + 12 - 80))
    frames = np.arange(len(actor))
    for i, s0 in enumerate(plain.starts):
        if i == middle:
            side = np.clip((frames - s0) * 1.3 / 30, 0.0, 1.0)     # across within the window
        else:
            side = np.full(len(actor), 0.0 if i < middle else 1.0)
        path = standing_pose()[SKEL.body_indices][None] + np.stack([side, 0 * side, 1 + 0 * side], -1)[:, None]
        x[:, i] = plain.split(path[None], x)[:, i]
    root = SKEL.body_root
    walked, faded = bounded.fuse(x, root=root)[0, :, root], plain.fuse(x, root=root)[0, :, root]
    steps = np.linalg.norm(np.diff(walked[:, [0, 2]], axis=0), axis=-1)
    fade_steps = np.linalg.norm(np.diff(faded[:, [0, 2]], axis=0), axis=-1)
    assert fade_steps.max() > 1.3 / 30                           # the cross-fade outruns even the stride
    # the weighted mean of one striding and two standing windows: well under the stride
    assert pace - 1e-9 <= steps.max() < 0.8 * 1.3 / 30
    assert steps.max() > pace + 1e-3                             # the striding window still counts
    np.testing.assert_allclose(walked[-1], faded[-1], atol=1e-9)   # it gets there


def test_the_actor_pace_cap_follows_the_actor_and_lets_keys_be_reached():
    from model_core.rig.tracks import KEY_PACE_MARGIN, actor_pace_cap

    walk = np.zeros((120, 2))
    walk[30:61, 0] = np.arange(31) * 0.02                # 0.6 m/s over frames 30-60, then stands
    walk[61:, 0] = walk[60, 0]
    cap = actor_pace_cap(walk, 1.5, 30.0, 0.01)
    np.testing.assert_allclose(cap[45], 1.5 * 0.02)
    np.testing.assert_allclose(cap[[5, 110]], 0.01)      # standing: the relocation floor
    assert cap[20:72].min() == pytest.approx(0.03)      # within half a second of its full pace
    keyed = np.zeros(120, dtype=bool)
    keyed[[90, 100]] = True
    keys = np.zeros((120, 2))
    keys[100] = [1.0, 0.0]                               # 1 m in 10 frames
    keyed_cap = actor_pace_cap(walk, 1.5, 30.0, 0.01, keyed, keys)
    np.testing.assert_allclose(keyed_cap[91:101], KEY_PACE_MARGIN * 0.1)
    np.testing.assert_array_equal(keyed_cap[:91], cap[:91])


def test_dilated_frames_on_clips_shorter_than_the_radius():
    from model_core.rig.tracks import dilated

    frames = np.zeros(10, dtype=bool)
    frames[[2, 8]] = True
    np.testing.assert_array_equal(dilated(frames, 1), [0, 1, 1, 1, 0, 0, 0, 1, 1, 1])
    assert dilated(frames, 8).all() and dilated(frames, 8).shape == (10,)   # np.convolve "same" gave 17
    assert not dilated(np.zeros(4, dtype=bool), 3).any()


def test_short_pinned_clip_samples_with_the_pace_cap():
    """16 frames pinned, falloff 8: the cap's pinned frames once made a 17-long mask (IndexError)."""
    model = ReMoS.from_config(load_config("cpu"), preset("cmu"), window=16)
    actor = np.repeat(standing_pose()[None], 16, axis=0)
    pins = Constraints.pins([preset("cmu").index("LeftHand")], actor + [0.0, 0.0, 0.5])
    from model_core.repairs import attached_repairs
    cfg = dataclasses.replace(model.config.sampler, steps=2)
    sampler = ReactionSampler(model, cfg, device="cpu", repairs=attached_repairs(cfg, model.config.cleanup))
    out = sampler.run(actor, pins).run_to_end()
    assert out.shape[1] == 16 and np.isfinite(out).all()


def test_follow_at_most_by_hand():
    from model_core.rig.tracks import follow_at_most
    path = np.array([[0.0], [0.0], [1.0], [1.0], [1.0], [1.0], [3.0], [3.0]])
    limit = np.full(len(path), 0.4)
    np.testing.assert_allclose(follow_at_most(path, limit)[:, 0], [0, 0, 0.4, 0.8, 1.0, 1.0, 1.4, 1.8])
    np.testing.assert_allclose(follow_at_most(path, np.full(len(path), 5.0)), path)   # never outrun
    # a faster allowance on one frame lets it catch up there
    limit[3] = 1.0
    np.testing.assert_allclose(follow_at_most(path, limit)[:5, 0], [0, 0, 0.4, 1.0, 1.0])


def test_each_batch_encodes_the_actor_once_unless_past_the_memory_budget(model, actor, monkeypatch):
    """Small network batches (the add-on's 4 windows per call on the CPU) encode each batch's actor
    once per stage, not at every step; past ACTOR_CACHE_BYTES (a long clip) they are encoded again
    at every step, with the same result."""
    from model_core import sampler as S

    calls = []
    for net in (model.body, model.hand):
        encode = net.encode_actor
        monkeypatch.setattr(net, "encode_actor", lambda a, *args, _e=encode, **kw: calls.append(len(a)) or _e(a, *args, **kw))
    run = sampler(model, window_batch=2).run(actor, variations=2, seed=4)
    kept = run.run_to_end()
    batches = -(-2 * len(run.starts) // 2)                 # (variation, window) items, 2 per call
    assert len(calls) == 2 * batches                       # once per batch, per stage
    calls.clear()
    monkeypatch.setattr(S, "ACTOR_CACHE_BYTES", 0)
    again = sampler(model, window_batch=2).run(actor, variations=2, seed=4).run_to_end()
    assert len(calls) == 2 * batches * 8                   # every batch at each of the 8 steps
    np.testing.assert_allclose(again, kept, atol=1e-6)


def test_continued_windows_follow_one_another_and_keep_the_seeds(model, actor):
    """long_clips = "continue": windows in order, each keyed on the clip so far; pins and
    keys are met, Progress counts every window of every variation, variation k = seed + k."""
    s = sampler(model, long_clips="continue", continue_context=6)
    rng = np.random.default_rng(1)
    targets = standing_pose(offset=(0.0, 0.0, 1.0))[None] + 0.05 * rng.normal(size=(40, SKEL.num_joints, 3))
    keys = Constraints.keyframes([3, 30], targets)
    run = s.run(actor, keys, variations=2, seed=4)
    assert s.run(actor, seed=4).starts == window_starts(40, 16, 6) == [0, 10, 20, 24]
    # the key at 30 would come 4 frames into the third window's new frames (a snap): the second
    # window ends 8 frames before it (the new frames but two, here the falloff too), so the third
    # approaches it over its new frames; with a short falloff as well (the window sets the lead)
    assert run.starts == [0, 10, 16, 24]
    assert sampler(model, long_clips="continue", continue_context=6, constraint_falloff=2).run(
        actor, keys, seed=4).starts == [0, 10, 16, 24]
    assert sampler(model, long_clips="continue", continue_context=4, constraint_falloff=2).run(
        actor, keys, seed=4).starts == [0, 12, 16, 24]    # the key on the third window's frame 14
    progress = list(run)
    assert [p.step for p in progress] == list(range(1, run.total + 1))
    assert run.total == 2 * len(run.starts) * 16 and {p.window for p in progress} == {0, 1, 2, 3}
    out = run.result
    assert out.shape == (2, 40, SKEL.num_joints, 3) and np.isfinite(out).all()
    assert np.linalg.norm(out[:, keys.mask] - targets[keys.mask], axis=-1).max() < 1e-4
    single = s.run(actor, keys, variations=1, seed=5).run_to_end()
    np.testing.assert_allclose(single[0], out[1], atol=1e-4)
    # the first window is a run of its own on its frames (without the root's pace cap, which a
    # clip that fits one window does not get)
    free = sampler(model, long_clips="continue", continue_context=6, bound_root_speed=False)
    whole = free.run(actor, keys, seed=4).run_to_end()[0]
    first = free.run(actor[:16], Constraints(keys.mask[:16], targets[:16]), seed=4).run_to_end()[0]
    np.testing.assert_allclose(whole[:16], first, atol=1e-4)
    fused = sampler(model).run(actor, keys, seed=4).run_to_end()
    assert np.abs(fused[0] - out[0]).mean() > 1e-3


def test_continued_windows_step_on_at_the_clip_so_fars_velocity(model, actor):
    """Each continuing window's first new frame is the clip's last frame plus its last step
    (body joints; no guidance or keys to move them afterwards): no jump where windows join."""
    free = dict(long_clips="continue", continue_context=6, contact_guidance=0.0, guidance=0.0, clearance=0.0,
                forward_speed=0.0)
    run = sampler(model, bound_root_speed=False, **free).run(actor, seed=1)
    body = run.run_to_end()[0][:, SKEL.body_indices].astype(np.float64)
    joins = [a + model.window for a in run.starts[:-1]]
    accel = np.linalg.norm(body[2:] - 2 * body[1:-1] + body[:-2], axis=-1).max(-1)   # centred on frames 1..N-2
    assert max(accel[j - 2] for j in joins) < 1e-5, [accel[j - 2] for j in joins]   # centred on j - 1
    assert np.median(accel) > 1e-3                        # the untrained network's own motion is rough
    # with the root speed bound the continued frames' root keeps to the actor's pace cap
    s = sampler(model, **free)
    bounded = s.run(actor, seed=1).run_to_end()[0]
    root = SKEL.index(SKEL.root)
    actor_step = np.linalg.norm(np.diff(actor[:, root, [0, 2]], axis=0), axis=-1).max()
    cap = max(s.config.relocation_speed / model.fps, s.config.actor_pace_factor * actor_step)
    steps = lambda out: np.linalg.norm(np.diff(out[model.window - 1:, root, [0, 2]], axis=0), axis=-1)
    assert steps(bounded).max() <= cap + 1e-6 < steps(run.result[0]).max()
    # ... its rise and fall included (where they leave the floor-plane step half the cap)
    rise = np.abs(np.diff(bounded[model.window - 1:, root, 1]))
    whole = np.linalg.norm(np.diff(bounded[model.window - 1:, root], axis=0), axis=-1)
    assert whole[rise < 0.8 * cap].max() <= cap + 1e-6 and rise.max() > 0.1 * cap


def test_continued_windows_keep_the_bones_of_the_clip_so_far(model, actor):
    """The untrained network's bones vary from frame to frame; carried on as known frames a
    stray foot added up window after window (a 0.98 m shin after 5 s with the starter). Each
    continuing window puts its bones at the lengths of the frames it continues."""
    free = dict(contact_guidance=0.0, guidance=0.0, bound_root_speed=False)
    run = sampler(model, long_clips="continue", continue_context=6, **free).run(actor, seed=2)
    out = run.run_to_end()[0].astype(np.float64)
    fused = sampler(model, **free).run(actor, seed=2).run_to_end()[0].astype(np.float64)
    bones = SKEL.body_bones
    body = lambda x: x[:, SKEL.body_indices]                                           # noqa: E731
    lengths = lambda x: np.linalg.norm(x[:, bones[:, 0]] - x[:, bones[:, 1]], axis=-1)  # noqa: E731
    # the last window's bones against the first's: 15 mm off on average (a join blends two
    # poses over its first `constraint_falloff` new frames, and a window's known frames are
    # such frames), 46 mm without the lengths kept; fused windows, each from noise: 3 mm
    off = lambda x: np.abs(lengths(body(x))[-4:] - np.median(lengths(body(x))[:16], axis=0)).mean()  # noqa: E731
    assert off(out) < 0.025 and off(fused) < 0.01, (off(out), off(fused))


def test_pins_are_sampled_with_fused_windows_even_where_continued_ones_are_asked_for(model, actor):
    """A continuing window cannot walk the body over to a pin in frames it has already fixed,
    so a clip with pins is fused, with a warning that says why; its pins are met."""
    rng = np.random.default_rng(1)
    targets = standing_pose(offset=(0.0, 0.0, 1.0))[None] + 0.05 * rng.normal(size=(40, SKEL.num_joints, 3))
    pins = Constraints.pins([SKEL.index("LeftHand")], targets)
    s = sampler(model, long_clips="continue", continue_context=6)
    with pytest.warns(RuntimeWarning, match="does not take pins"):
        run = s.run(actor, pins, seed=0)
    assert not run.continuing and run.starts == run.windows.starts
    out = run.run_to_end()
    np.testing.assert_allclose(out, sampler(model).run(actor, pins, seed=0).run_to_end(), atol=1e-5)
    assert s.run(actor, Constraints.keyframes([3], targets), seed=0).continuing   # full-pose keys continue


def test_continue_context_must_leave_new_frames(model):
    with pytest.raises(ValueError, match="continue_context = 16 frames leaves nothing new"):
        sampler(model, long_clips="continue", continue_context=16)
    with pytest.raises(ConfigError, match="long_clips must be 'fused' or 'continue'"):
        dataclasses.replace(model.config.sampler, long_clips="chain")


def _network_inputs(m, monkeypatch):
    seen = []
    real = m.body.denoise
    monkeypatch.setattr(m.body, "denoise", lambda x_t, *a, **k: (seen.append(x_t.clone()), real(x_t, *a, **k))[1])
    return seen


def test_a_model_trained_on_known_frames_sees_its_keys_clean(model, actor, monkeypatch):
    """model.known_frames > 0: frames known whole enter the body network clean on every step
    (a pin, one joint of a frame, stays forward-noised); otherwise they enter noised."""
    rng = np.random.default_rng(2)
    targets = standing_pose(offset=(0.0, 0.0, 1.0))[None] + 0.05 * rng.normal(size=(16, SKEL.num_joints, 3))
    keys = Constraints.keyframes([0, 1, 2, 9], targets).merged(Constraints.pins([SKEL.index("LeftHand")], targets))
    cfg = model.config
    knowing = ReMoS.from_config(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, known_frames=0.5)),
                                SKEL, window=16)
    knowing.load_state_dict(model.state_dict())
    for m, clean in ((knowing, True), (model, False)):
        seen = _network_inputs(m, monkeypatch)
        sampler(m, guidance=0.0).run(actor[:16], keys, seed=0).run_to_end()
        monkeypatch.undo()
        run = sampler(m).run(actor[:16], keys, seed=0)
        ws = run.windows
        world = np.broadcast_to(targets[:, SKEL.body_indices], (1, 16, SKEL.num_body, 3))
        want = m.standardize("body", torch.as_tensor(ws.split(world, np.zeros((1, 1, 16, SKEL.num_body, 3))),
                                                     dtype=torch.float32)[0])
        frames = [0, 1, 2, 9]
        gaps = [float((x[:, frames] - want[:, frames]).abs().max()) for x in seen]
        assert len(seen) == 8
        if clean:
            assert max(gaps) < 1e-4, gaps
        else:
            assert min(gaps[:-1]) > 1e-2, gaps
        hand = list(SKEL.body_indices).index(SKEL.index("LeftHand"))
        pinned_free_frame = [float((x[:, 5, hand] - want[:, 5, hand]).abs().max()) for x in seen]
        assert min(pinned_free_frame[:-1]) > 1e-2


def test_bones_kept_with_the_feet_where_they_are():
    """`with_bone_lengths` with legs: every bone at its length, each ankle where it was (the leg
    bends to reach it) and the toes carried with it; without legs the foot hangs off the knee."""
    from model_core.repairs.feet import body_leg_chains
    from model_core.rig.solve import bone_lengths, with_bone_lengths

    body = standing_pose()[SKEL.body_indices][None].repeat(3, axis=0)
    bones, legs = SKEL.body_bones, body_leg_chains(SKEL)
    lengths = bone_lengths(body, bones)
    stray = body.copy()
    hip, knee, ankle, below = legs[0]
    stray[:, [ankle] + below] += [0.0, 0.03, 0.02]              # the foot strayed toward the hip
    out = with_bone_lengths(stray, bones, lengths, legs)
    got = np.linalg.norm(out[:, bones[:, 0]] - out[:, bones[:, 1]], axis=-1)
    np.testing.assert_allclose(got, np.broadcast_to(lengths, got.shape), atol=1e-9)
    np.testing.assert_allclose(out[:, ankle], stray[:, ankle], atol=1e-9)
    np.testing.assert_allclose(out[:, below] - out[:, ankle, None], stray[:, below] - stray[:, ankle, None], atol=1e-9)
    hanging = with_bone_lengths(stray, bones, lengths)
    assert np.linalg.norm(hanging[:, ankle] - stray[:, ankle], axis=-1).min() > 0.01


def test_planted_feet_are_held_still_where_the_network_creeps_them():
    """`hold_planted_feet`: a foot on the floor creeping 4 mm a frame stays put (the leg bends
    to it, bones kept) while a swinging foot is left alone; the known frames are not touched and
    a contact running on from them stays where they left the foot."""
    from model_core.config import CleanupConfig
    from model_core.repairs.feet import body_leg_chains, hold_planted_feet

    n, known, fps = 40, 8, 30.0
    body = np.repeat(standing_pose()[SKEL.body_indices][None], n, axis=0)
    (lhip, lknee, lankle, lbelow), (rhip, rknee, rankle, rbelow) = body_leg_chains(SKEL)
    creep = 0.004 * np.arange(n)
    body[:, [lankle] + lbelow, 2] += creep[:, None]                   # left foot: creeps forward
    swing = np.clip(np.arange(n) - 10, 0, None) * 0.05              # right foot: swings off at frame 10
    body[:, [rankle] + rbelow, 2] += swing[:, None]
    body[:, [rankle] + rbelow, 1] += np.where(swing > 0, 0.15, 0.0)[:, None]
    feet = [list(SKEL.body_indices).index(j) for j in SKEL.indices(SKEL.feet)]
    level = {j: float(body[:, j, 1].min()) for j in feet}
    out = hold_planted_feet(body[None], body_leg_chains(SKEL), level, known, CleanupConfig(), fps)[0]
    np.testing.assert_array_equal(out[:known], body[:known])
    left = out[known:, lankle][:, [0, 2]]
    assert np.linalg.norm(left - body[known - 1, lankle][[0, 2]], axis=-1).max() < 2e-3
    assert np.linalg.norm(body[known:, lankle][:, [0, 2]] - body[known - 1, lankle][[0, 2]], axis=-1).max() > 0.1
    for a, b in ((lhip, lknee), (lknee, lankle)):   # (the creep stretched the input's shin)
        length = np.linalg.norm(out[known:, a] - out[known:, b], axis=-1)
        np.testing.assert_allclose(length, np.median(np.linalg.norm(body[:, a] - body[:, b], axis=-1)), atol=1e-6)
    np.testing.assert_allclose(out[16:, rankle], body[16:, rankle], atol=1e-9)   # past its ease-out


def test_a_held_foot_bends_its_knee_toward_the_toes():
    """A held foot's leg bends its knee toward the toes, not the way the network's knee leaned
    (nearly straight, its bend plane flips: the demo's knee jumped 235 mm in a frame)."""
    from model_core.config import CleanupConfig
    from model_core.repairs.feet import body_leg_chains, hold_planted_feet

    n, known, fps = 30, 4, 30.0
    body = np.repeat(standing_pose()[SKEL.body_indices][None], n, axis=0)
    hip, knee, ankle, below = body_leg_chains(SKEL)[0]
    forward = np.array([0.0, 0.0, 1.0])
    top = body[0, hip]
    # the network's knee bent backward; its foot, toes forward, slides back 3 mm a frame
    body[:, knee] = top + [0.0, -0.40, -0.10]
    body[:, ankle] = top + [0.0, -0.78, 0.0]
    body[:, below] = body[:, ankle, None] + [0.0, -0.05, 0.12]
    body[known:, [ankle] + below] -= (0.003 * np.arange(1, n - known + 1))[:, None, None] * forward
    feet = [list(SKEL.body_indices).index(j) for j in SKEL.indices(SKEL.feet)]
    level = {j: float(body[:, j, 1].min()) for j in feet}
    out = hold_planted_feet(body[None], body_leg_chains(SKEL), level, known, CleanupConfig(), fps)[0]
    held = np.flatnonzero(np.linalg.norm(out[:, ankle] - body[:, ankle], axis=-1) > 0.02)
    assert len(held) > 5
    lean = (out[held, knee] - 0.5 * (out[held, hip] + out[held, ankle])) @ forward
    assert lean.min() > 0.0, lean
