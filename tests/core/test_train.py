"""Training on the real CMU pair: loss falls, checkpoints resume, configs are honoured."""
import dataclasses

import pytest
import torch

from model_core.checkpoint import load_checkpoint, read_payload
from model_core.config import ConfigError, load_config
from model_core.motion.dataset import build_datasets
from model_core.skeleton import preset
from model_core.research.train import train, validation_loss


def small_config(cmu_pair_dir, tmp_path, steps):
    cfg = load_config("cmu_starter")
    data = dataclasses.replace(cfg.data, root=str(cmu_pair_dir.parent))
    tr = dataclasses.replace(cfg.train, steps=steps, batch_size=8, log_every=10, validate_every=10 ** 6,
                             checkpoint_every=10, out_dir=str(tmp_path / "run"), stages=("body",))
    return dataclasses.replace(cfg, data=data, train=tr)


@pytest.mark.slow
def test_a_few_steps_lower_the_loss_on_real_data_and_resume_takes_the_new_options(cmu_pair_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = small_config(cmu_pair_dir, tmp_path, steps=40)
    train_set, _ = build_datasets(cfg.data, preset("cmu"))
    train_set.augment = False
    untrained = small_config(cmu_pair_dir, tmp_path / "zero", steps=1)
    first = load_checkpoint(train(untrained))
    final = load_checkpoint(train(cfg))
    before = validation_loss(first, "body", train_set, "cpu")
    after = validation_loss(final, "body", train_set, "cpu")
    assert after < 0.7 * before, (before, after)
    info = final.checkpoint_extra["train"]
    assert info["train_windows"] == len(train_set) and info["stages"]["body"]["steps"] == 40

    # resume: stop at 20 (last.pt written every 10 steps), continue to 30 with a changed lr
    cfg20 = small_config(cmu_pair_dir, tmp_path / "r", steps=20)
    train(cfg20)
    state = read_payload(tmp_path / "r" / "run" / "last.pt")["extra"]["resume"]
    assert state["stage_index"] == 1            # the body stage finished
    cfg30 = dataclasses.replace(cfg20, train=dataclasses.replace(cfg20.train, steps=30, lr=5e-4))
    out = train(cfg30, resume=True)
    assert load_checkpoint(out).config.train.lr == 5e-4
    changed = dataclasses.replace(cfg30, model=dataclasses.replace(cfg30.model, d_model=32, heads=2))
    with pytest.raises(ValueError, match=r"\[model\] differs"):
        train(changed, resume=True)


def test_root_relative_training_fits_the_statistics_in_the_networks_layout(cmu_pair_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = small_config(cmu_pair_dir, tmp_path, steps=2)
    layouts = {}
    for flag in (False, True):
        c = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, root_relative=flag),
                                train=dataclasses.replace(cfg.train, out_dir=str(tmp_path / str(flag))))
        layouts[flag] = load_checkpoint(train(c))
    skel = preset("cmu")
    foot, root = skel.body_names.index("LeftFoot"), skel.body_root
    window, relative = layouts[False], layouts[True]
    assert torch.equal(window.body_std[root], relative.body_std[root])   # the root is the same
    # the foot's statistics now describe where it is relative to the hips: the pair's walk
    # across the floor no longer sets its scale
    assert float(relative.body_std[foot, [0, 2]].max()) < 0.6 * float(window.body_std[foot, [0, 2]].min())
    assert relative.config.model.root_relative and not window.config.model.root_relative


def test_fine_tuning_starts_from_the_checkpoint_and_refuses_another_model(cmu_pair_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = small_config(cmu_pair_dir, tmp_path, steps=3)
    source = train(cfg)
    # a fine-tune may change the loss, how windows are drawn (augmentations) and how the
    # network's weights are used (model.skip_sigma, model.heads), not the data or the shapes
    heads = 2 if cfg.model.heads != 2 else 4
    tuned_cfg = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, acceleration=20.0),
                                    model=dataclasses.replace(cfg.model, skip_sigma=1.0, heads=heads),
                                    data=dataclasses.replace(cfg.data, time_reverse=0.5, time_warp=0.0),
                                    train=dataclasses.replace(cfg.train, steps=1, lr=0.0, init_from=str(source),
                                                              out_dir=str(tmp_path / "tuned")))
    before, after = load_checkpoint(source), load_checkpoint(train(tuned_cfg))
    for (name, a), b in zip(before.state_dict().items(), after.state_dict().values()):
        assert torch.equal(a, b), name                 # weights and statistics carried over
    assert after.config.loss.acceleration == 20.0 and after.config.model.skip_sigma == 1.0
    assert after.config.model.heads == heads and after.body.layers[0].self_attn.heads == heads
    record = after.checkpoint_extra["train"]
    assert record["fine_tuned_from"]["path"] == str(source) and record["stages"]["body"]["fine_tuned"]
    assert record["fine_tuned_from"]["train"]["stages"]["body"]["steps"] == 3
    other = dataclasses.replace(tuned_cfg, model=dataclasses.replace(tuned_cfg.model, d_model=32, heads=2))
    with pytest.raises(ValueError, match=r"fine-tune from .*\[model\] differs"):
        train(other)
    shorter = dataclasses.replace(tuned_cfg, data=dataclasses.replace(tuned_cfg.data, window=16))
    with pytest.raises(ValueError, match=r"fine-tune from .*\[data\] differs"):
        train(shorter)


def test_a_fine_tune_into_window_feet_then_foot_steps_refits_the_body_statistics_and_keeps_the_weights(cmu_pair_dir, tmp_path):
    torch.set_num_threads(1)
    cfg = small_config(cmu_pair_dir, tmp_path, steps=2)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, root_relative=True))
    source = load_checkpoint(train(cfg))
    tuned_cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, window_feet=True),
                                    train=dataclasses.replace(cfg.train, steps=1, lr=0.0,
                                                              init_from=str(tmp_path / "run" / "final.pt"),
                                                              out_dir=str(tmp_path / "tuned")))
    tuned = load_checkpoint(train(tuned_cfg))
    assert tuned.config.model.window_feet
    skel = preset("cmu")
    feet, root = skel.feet_in_body, skel.body_root
    others = [j for j in range(skel.num_body) if j not in set(feet.tolist())]
    # the feet now carry how far the person walks within the window (+Z, the actor's facing):
    # their scale grows along it; the rest is as it was
    assert bool((tuned.body_std[feet, 2] > 1.15 * source.body_std[feet, 2]).all())
    assert torch.allclose(tuned.body_std[others], source.body_std[others], rtol=0.05)
    assert torch.equal(tuned.body_std[root], source.body_std[root]) or \
        torch.allclose(tuned.body_std[root], source.body_std[root], rtol=0.05)
    assert torch.equal(tuned.hand_std, source.hand_std) and torch.equal(tuned.hand_mean, source.hand_mean)
    for name, weight in source.body.state_dict().items():
        assert torch.equal(weight, tuned.body.state_dict()[name]), name
    # on to per-frame foot steps: the feet's floor-plane scale shrinks to a step's, heights stay
    stepped_cfg = dataclasses.replace(tuned_cfg, model=dataclasses.replace(tuned_cfg.model, foot_velocity=True),
                                      train=dataclasses.replace(tuned_cfg.train, init_from=str(tmp_path / "tuned" / "final.pt"),
                                                                out_dir=str(tmp_path / "stepped")))
    stepped = load_checkpoint(train(stepped_cfg))
    assert bool((stepped.body_std[feet][:, [0, 2]] < 0.5 * tuned.body_std[feet][:, [0, 2]]).all())
    assert torch.allclose(stepped.body_std[feet, 1], tuned.body_std[feet, 1], rtol=0.05)
    assert torch.allclose(stepped.body_std[others], tuned.body_std[others], rtol=0.05)


def test_the_phase_clock_cuts_each_phase_to_its_last_step_once_its_share_is_spent(monkeypatch):
    from model_core.research import train as train_module
    now = [0.0]
    monkeypatch.setattr(train_module.time, "time", lambda: now[0])
    # 60 s for one stage of 10 pretraining + 30 pair steps: shares 15 s and 45 s
    clock = train_module.PhaseClock(60.0, pretrain=10, total=40, stages=1)
    ran, step = [], -1
    while step + 1 < 40:
        step = clock.next_step(step + 1)
        ran.append(step)
        now[0] += 4.0                                   # every step takes 4 s
    assert ran[:5] == [0, 1, 2, 3, 9]                  # 16 s > 15 s at step 4: jump to 9
    assert ran[5:17] == list(range(10, 22)) and ran[17:] == [39]   # 48 s > 45 s at step 22
    assert [s["phase"] for s in clock.stops] == ["single-person", "pair"]
    unlimited = train_module.PhaseClock(0.0, pretrain=10, total=40, stages=1)
    assert [unlimited.next_step(s) for s in range(40)] == list(range(40))


def test_a_time_budget_ends_the_run_early_and_saves_it(cmu_pair_dir, tmp_path):
    torch.set_num_threads(1)
    # a ceiling that takes minutes to run out, so an ignored budget fails the time bound, not hangs
    cfg = small_config(cmu_pair_dir, tmp_path, steps=600)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, time_budget_minutes=0.05))
    final = load_checkpoint(train(cfg))
    body = final.checkpoint_extra["train"]["stages"]["body"]
    assert body["seconds"] < 30 and body["budget_stops"][0]["phase"] == "pair"
    assert body["budget_stops"][0]["at_step"] < 600


def test_a_recipe_chains_its_runs_each_from_the_one_before(cmu_pair_dir, tmp_path, capsys):
    """A [[run]] changes what it names and keeps the rest; each run starts from the weights of
    the one before it; a finished run is kept when the recipe starts again; --set applies to all."""
    from model_core.__main__ import main as cli
    from model_core.research.train import is_recipe, load_recipe

    torch.set_num_threads(1)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(f'''base = "cmu_starter"
[data]
root = "{cmu_pair_dir.parent}"
[train]
batch_size = 4
log_every = 1
validate_every = 1000000
checkpoint_every = 1000000
stages = ["body"]
[[run]]
name = "first"
[run.train]
steps = 2
[[run]]
name = "second"
[run.model]
heads = 2
[run.loss]
bone = 400.0
''')
    assert is_recipe(recipe) and not is_recipe("cmu_starter")
    runs = load_recipe(recipe, {"train": {"steps": 1}})
    assert [r.name for r in runs] == ["first", "second"]
    assert (runs[0].config.model.heads, runs[1].config.model.heads) == (4, 2)
    assert runs[1].config.loss.bone == 400.0 and runs[1].config.train.batch_size == 4
    assert runs[0].config.train.steps == runs[1].config.train.steps == 1      # the assignment wins
    out = tmp_path / "runs"
    assert cli(["train", "--config", str(recipe), "--out", str(out), "--set", "model.d_model=16",
                "--set", "model.ffn=32"]) == 0
    final = load_checkpoint(out / "second" / "final.pt")
    assert final.config.model.heads == 2 and final.config.model.d_model == 16
    record = final.checkpoint_extra["train"]
    assert record["fine_tuned_from"]["path"] == str(out / "first" / "final.pt")
    assert record["stages"]["body"]["steps"] == 2 and "fine_tuned_from" not in record["fine_tuned_from"]["train"]
    first_written = (out / "first" / "final.pt").stat().st_mtime_ns
    (out / "second" / "final.pt").unlink()
    assert cli(["train", "--config", str(recipe), "--out", str(out), "--set", "model.d_model=16",
                "--set", "model.ffn=32"]) == 0
    assert (out / "first" / "final.pt").stat().st_mtime_ns == first_written and (out / "second" / "final.pt").exists()
    assert "first: " in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "cmu_starter"\n[[run]]\nname = "a"\n[run.train]\ninit_from = "x.pt"\n')
    with pytest.raises(ConfigError, match="chains its runs"):
        load_recipe(bad)
