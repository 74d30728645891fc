import math

import torch

from model_core.config import LossConfig
from model_core import losses


def test_reconstruction_is_mean_squared_error():
    a, b = torch.zeros(1, 2, 2, 3), torch.full((1, 2, 2, 3), 2.0)
    assert math.isclose(float(losses.reconstruction_loss(a, b)), 4.0)


def test_reaction_loss_hand_computed():
    actor = torch.zeros(1, 1, 2, 3)
    target = torch.tensor([[[[1.0, 0, 0], [3.0, 0, 0]]]])
    pred = torch.tensor([[[[2.0, 0, 0], [3.0, 0, 0]]]])
    # joint 0: weight exp(-1), |1 - 2| = 1; joint 1: exact -> mean over 2 joints
    expected = math.exp(-1.0) * 1.0 / 2
    assert math.isclose(float(losses.reaction_loss(pred, target, actor)), expected, rel_tol=1e-6)


def test_velocity_and_acceleration_losses_hand_computed():
    target = torch.zeros(1, 3, 1, 3)
    pred = torch.zeros(1, 3, 1, 3)
    pred[0, 1, 0, 0] = 1.0          # positions x: 0, 1, 0
    # velocities 1, -1 vs 0, 0 -> mean of squares 1; acceleration -2 vs 0 -> 4
    assert math.isclose(float(losses.velocity_loss(pred, target)), 1.0)
    assert math.isclose(float(losses.acceleration_loss(pred, target)), 4.0)


def test_bone_loss_and_wrist_rooted_lengths():
    bones = torch.tensor([[1, 0]])
    target = torch.tensor([[[[0.0, 0, 0], [1.0, 0, 0]]]])
    pred = torch.tensor([[[[0.0, 0, 0], [3.0, 0, 0]]]])
    assert math.isclose(float(losses.bone_loss(pred, target, bones)), 4.0)
    lengths = losses.bone_lengths(pred, bones, torch.tensor([1]))
    assert lengths.flatten().tolist() == [3.0, 3.0]


def test_foot_loss_counts_only_frames_in_contact():
    feet = torch.tensor([0])
    target = torch.zeros(1, 3, 1, 3)
    target[0, 2, 0, 0] = 1.0        # planted, then moves fast (no contact on the 2nd step)
    contact = losses.foot_contact(target, feet, speed=0.01)
    assert contact.flatten().tolist() == [1.0, 0.0]
    pred = torch.zeros(1, 3, 1, 3)
    pred[0, 1, 0, 0] = 0.5          # slides 0.5 while in contact, then stays
    assert math.isclose(float(losses.foot_loss(pred, contact, feet)), 0.25 / 2)


def test_total_uses_paper_weights():
    cfg = LossConfig()
    assert (cfg.reconstruction, cfg.reaction, cfg.velocity, cfg.acceleration, cfg.bone, cfg.foot) == (10, 10, 10, 1, 1, 20)
    x = torch.randn(2, 4, 3, 3)
    total, terms = losses.stage_losses(x, x, x, x, x * 0, cfg, bones=torch.tensor([[1, 0]]))
    assert float(total) == 0.0 and all(v == 0.0 for v in terms.values())


def test_foot_terms_use_world_velocity_when_the_actor_root_moves():
    # reactor foot planted in the world while the actor walks +Z: in the actor-root frame the
    # foot moves backwards; adding the root path back makes it a contact with zero sliding
    root = torch.zeros(1, 4, 3)
    root[0, :, 2] = torch.arange(4) * 0.05
    target = torch.zeros(1, 4, 1, 3) - root[:, :, None, :]
    cfg = LossConfig()
    bones = torch.zeros(0, 2, dtype=torch.long)
    _, with_root = losses.stage_losses(target, target, target, target, target, cfg, bones=bones,
                                       feet=torch.tensor([0]), root_motion=root, use_foot=True)
    slid = target.clone()
    slid[0, 2:, 0, 0] += 0.1
    _, sliding = losses.stage_losses(slid, target, slid, target, target, cfg, bones=bones,
                                     feet=torch.tensor([0]), root_motion=root, use_foot=True)
    _, no_root = losses.stage_losses(slid, target, slid, target, target, cfg, bones=bones,
                                     feet=torch.tensor([0]), root_motion=None, use_foot=True)
    assert with_root["foot"] == 0.0 and sliding["foot"] > 0.0 and no_root["foot"] == 0.0


def test_reconstruction_weight_scales_each_window():
    a, b = torch.zeros(2, 3, 4, 3), torch.ones(2, 3, 4, 3)
    b[1] *= 2.0                                   # squared errors 1 and 4 per coordinate
    assert math.isclose(float(losses.reconstruction_loss(a, b, torch.tensor([1.0, 1.0]))), 2.5)
    assert math.isclose(float(losses.reconstruction_loss(a, b, torch.tensor([4.0, 0.0]))), 2.0)


def test_with_the_skip_each_steps_reconstruction_is_weighted_by_one_over_c_out_squared(monkeypatch):
    """model.skip_sigma: the recon term is EDM's, the network's own target at unit weight."""
    import dataclasses

    from model_core.config import load_config
    from model_core.model import ReMoS
    from model_core.skeleton import preset
    config = load_config("cpu")
    config = dataclasses.replace(config, model=dataclasses.replace(config.model, skip_sigma=1.0))
    torch.manual_seed(0)
    model = ReMoS.from_config(config, preset("cmu"), window=8)
    j = model.skeleton.num_body
    batch = {"actor_body": torch.randn(4, 8, j, 3), "reactor_body": torch.randn(4, 8, j, 3)}
    seen, real = {}, losses.reconstruction_loss

    def recording(pred, target, weight=None):
        seen["w"] = weight
        return real(pred, target, weight)
    monkeypatch.setattr(losses, "reconstruction_loss", recording)
    model.stage_loss("body", batch, generator=torch.Generator().manual_seed(3))
    # stage_loss draws the steps first from its generator
    t = torch.randint(0, model.schedule.num_steps, (4,), generator=torch.Generator().manual_seed(3))
    assert torch.allclose(seen["w"], model.body.skip_out[t] ** -2)
    assert float(seen["w"].min()) >= 1.0 - 1e-6            # c_out <= s = 1


def test_kinematic_weight_scales_each_windows_squared_terms_but_not_the_reaction():
    """kinematic_weight (B,) weighs velocity, acceleration, bone and foot per window."""
    torch.manual_seed(0)
    pred, target, actor = torch.randn(2, 6, 3, 3), torch.randn(2, 6, 3, 3), torch.randn(2, 6, 3, 3)
    pred_std, target_std = torch.randn(2, 6, 3, 3), torch.randn(2, 6, 3, 3)
    bones, feet = torch.tensor([[1, 0], [2, 1]]), torch.tensor([2])
    kw = dict(bones=bones, feet=feet, use_foot=True, contact_speed=10.0)  # every frame in contact
    _, both = losses.stage_losses(pred_std, target_std, pred, target, actor, LossConfig(), **kw)
    _, first = losses.stage_losses(pred_std[:1], target_std[:1], pred[:1], target[:1], actor[:1],
                                   LossConfig(), **kw)
    _, weighted = losses.stage_losses(pred_std, target_std, pred, target, actor, LossConfig(),
                                      kinematic_weight=torch.tensor([2.0, 0.0]), **kw)
    for term in ("vel", "acc", "bone", "foot"):
        assert math.isclose(weighted[term], first[term], rel_tol=1e-5), term
        assert not math.isclose(weighted[term], both[term], rel_tol=1e-3), term
    assert weighted["reaction"] == both["reaction"] and weighted["recon"] == both["recon"]


def test_noise_weighted_squared_gives_the_kinematic_terms_edms_weight(monkeypatch):
    """loss.noise_weighted = "squared": the same 1 / c_out^2 as the reconstruction; default none."""
    import dataclasses

    from model_core.config import load_config
    from model_core.model import ReMoS
    from model_core.skeleton import preset
    base = load_config("cpu")
    seen, real = {}, losses.acceleration_loss

    def recording(pred, target, weight=None):
        seen["w"] = weight
        return real(pred, target, weight)
    monkeypatch.setattr(losses, "acceleration_loss", recording)
    for mode in ("reconstruction", "squared"):
        config = dataclasses.replace(base, model=dataclasses.replace(base.model, skip_sigma=1.0),
                                     loss=dataclasses.replace(base.loss, noise_weighted=mode))
        torch.manual_seed(0)
        model = ReMoS.from_config(config, preset("cmu"), window=8)
        j = model.skeleton.num_body
        batch = {"actor_body": torch.randn(4, 8, j, 3), "reactor_body": torch.randn(4, 8, j, 3)}
        model.stage_loss("body", batch, generator=torch.Generator().manual_seed(3))
        t = torch.randint(0, model.schedule.num_steps, (4,), generator=torch.Generator().manual_seed(3))
        if mode == "reconstruction":
            assert seen["w"] is None
        else:
            assert torch.allclose(seen["w"], model.body.skip_out[t] ** -2)


def test_noise_weighted_names_its_choices():
    import pytest

    from model_core.config import ConfigError
    with pytest.raises(ConfigError, match="noise_weighted"):
        LossConfig(noise_weighted="all")


def test_known_frames_enter_the_body_network_clean_while_training_only():
    """model.known_frames: in that share of the training windows a leading run or scattered
    keys enter the network as their true values; validation (eval mode) never sees them."""
    import dataclasses

    from model_core.config import load_config
    from model_core.known_frames import MIN_FREE, draw_known_frames
    from model_core.model import ReMoS
    from model_core.skeleton import preset
    config = load_config("cpu")
    config = dataclasses.replace(config, model=dataclasses.replace(config.model, known_frames=0.5))
    torch.manual_seed(0)
    model = ReMoS.from_config(config, preset("cmu"), window=16)
    j, b = model.skeleton.num_body, 64
    batch = {"actor_body": torch.randn(b, 16, j, 3), "reactor_body": torch.randn(b, 16, j, 3)}
    inputs = []
    model.body.register_forward_pre_hook(lambda _, args: inputs.append(args[0].detach().clone()))
    x0 = model.standardize("body", batch["reactor_body"])
    model.train()
    model.stage_loss("body", batch, generator=torch.Generator().manual_seed(3))
    clean = (inputs[-1] == x0).all(-1).all(-1)                         # (B, N) frames entered clean
    windows = clean.any(-1)
    assert 0.3 < float(windows.float().mean()) < 0.7
    assert int(clean.sum(-1).max()) <= 16 - MIN_FREE
    assert not clean[~windows].any()
    model.eval()
    model.stage_loss("body", batch, generator=torch.Generator().manual_seed(3))
    assert not (inputs[-1] == x0).all(-1).all(-1).any()
    mask = draw_known_frames(4000, 24, 0.5, "cpu", torch.Generator().manual_seed(0))
    leading = mask[:, 0] & (mask[:, 1:] <= mask[:, :-1]).all(-1)
    assert abs(float(mask.any(-1).float().mean()) - 0.5) < 0.05 and mask.sum(-1).max() <= 24 - MIN_FREE
    assert float(leading.float().mean()) > 0.3                          # mostly leading runs
