"""GenerationSettings and build_configs on the real starter checkpoint: defaults, quality, `--set`
typing and unknown keys, hand contact, reaction strength, limits, TOML files."""
from __future__ import annotations

import dataclasses

import pytest

from model_core.checkpoint import load_checkpoint
from model_core.config import ConfigError
from model_core.limits import DEFAULT_LIMITS, InputError
from model_core.settings import (QUALITIES, STARTER, GenerationSettings, build_configs, make_pipeline)


@pytest.fixture(scope="module")
def starter():
    """The bundled starter checkpoint, loaded on the CPU."""
    if not STARTER.is_file():
        pytest.skip(f"the starter checkpoint {STARTER} is not present")
    return load_checkpoint(STARTER, device="cpu")


def test_defaults_are_the_stored_config_at_fast_quality(starter):
    s = GenerationSettings()
    assert (s.model, s.quality, s.seed, s.variations, s.reaction_strength) == ("", "fast", 0, 1, None)
    assert s.hand_contact and s.clean_up and s.device == "auto" and s.threads == 0 and s.overrides == ()
    assert s.model_path() == STARTER
    cfg = build_configs(s, starter)
    stored = starter.config.sampler
    assert cfg.sampler == dataclasses.replace(stored, method="dpmpp2m", steps=5)
    assert cfg.cleanup == starter.config.cleanup
    assert (cfg.variations, cfg.seed, cfg.device, cfg.limits) == (1, 0, "auto", DEFAULT_LIMITS)
    # the starter's own body/hand strengths stay when the settings name none
    assert cfg.sampler.stage_reaction_strength("body") == stored.reaction_strength
    assert cfg.sampler.stage_reaction_strength("hand") == stored.stage_reaction_strength("hand")


@pytest.mark.parametrize("quality", list(QUALITIES))
def test_quality_picks_sampler_and_steps(starter, quality):
    cfg = build_configs(GenerationSettings(quality=quality), starter)
    assert (cfg.sampler.method, cfg.sampler.steps) == QUALITIES[quality]
    assert QUALITIES["fast"] == ("dpmpp2m", 5) and QUALITIES["best"] == ("ddim", 50)


def test_unknown_quality_and_device_are_refused():
    with pytest.raises(ConfigError, match="quality must be one of fast, balanced, best"):
        GenerationSettings(quality="draft")
    with pytest.raises(ConfigError, match="device must be one of"):
        GenerationSettings(device="tpu")
    with pytest.raises(ConfigError, match="reaction strength must lie in 0-10"):
        GenerationSettings(reaction_strength=11.0)


def test_set_assignments_are_typed_as_toml_reads_them(starter):
    s = GenerationSettings().with_assignments(
        ["sampler.steps=20", "threads=4", "sampler.long_clips=fused", "cleanup.steps=false",
         "sampler.relocation_speed=1", "quality=best", "seed=3", "reaction_strength=0.75"])
    assert (s.threads, s.quality, s.seed, s.reaction_strength) == (4, "best", 3, 0.75)
    cfg = build_configs(s, starter)
    assert cfg.sampler.steps == 20 and cfg.sampler.method == "ddim"          # the override beats the quality's
    assert cfg.sampler.long_clips == "fused" and cfg.cleanup.steps is False
    assert cfg.sampler.relocation_speed == 1.0 and isinstance(cfg.sampler.relocation_speed, float)
    assert cfg.seed == 3
    # later assignments win; the model's strength comes back with "model"
    again = s.with_assignments(["sampler.steps=7", "reaction_strength=model"])
    assert build_configs(again, starter).sampler.steps == 7 and again.reaction_strength is None


@pytest.mark.parametrize("item, message", [
    ("sampler.stepz=20", "sampler has no key 'stepz'"),
    ("render.steps=20", "SECTION one of sampler, cleanup, limits"),
    ("steps=20", "not a setting"),
    ("overrides=1", "not a setting"),
    ("sampler.steps", "write KEY=VALUE"),
    ("threads=four", "threads must be a whole number"),
    ("clean_up=1", "clean_up must be true or false"),
    ("reaction_strength=strong", "reaction_strength must be a number"),
])
def test_bad_assignments_say_what_to_fix(item, message):
    with pytest.raises(ConfigError, match=message):
        GenerationSettings().with_assignments([item])


def test_override_types_are_checked_against_the_config(starter):
    with pytest.raises(ConfigError, match=r"sampler\.steps must be an integer"):
        build_configs(GenerationSettings().with_assignments(["sampler.steps=2.5"]), starter)
    with pytest.raises(ConfigError, match=r"cleanup\.lock_feet must be true or false"):
        build_configs(GenerationSettings().with_assignments(["cleanup.lock_feet=1"]), starter)
    with pytest.raises(ConfigError, match="long_clips must be 'fused' or 'continue'"):
        build_configs(GenerationSettings().with_assignments(["sampler.long_clips=stitched"]), starter)


def test_hand_contact_off_turns_contact_guidance_off(starter):
    assert starter.config.sampler.contact_guidance > 0
    cfg = build_configs(GenerationSettings(hand_contact=False), starter)
    assert cfg.sampler.contact_guidance == 0.0
    assert build_configs(GenerationSettings(), starter).sampler.contact_guidance == \
        starter.config.sampler.contact_guidance


def test_reaction_strength_is_the_whole_reactions(starter):
    assert starter.config.sampler.stage_reaction_strength("body") != starter.config.sampler.stage_reaction_strength("hand")
    cfg = build_configs(GenerationSettings(reaction_strength=0.75), starter)
    assert cfg.sampler.stage_reaction_strength("body") == cfg.sampler.stage_reaction_strength("hand") == 0.75


def test_steps_asked_for_are_checked_against_the_schedule(starter):
    T = starter.schedule.num_steps
    for method, steps, message in (("ddim", T + 1, "sampler.steps .* must be from 1 to"),
                                   ("dpmpp2m", 0, "sampler.steps must be at least 1"),
                                   ("ddpm", 7, f"ddpm always runs all {T} steps")):
        with pytest.raises(ValueError, match=message):
            build_configs(GenerationSettings().with_assignments([f"sampler.method={method}", f"sampler.steps={steps}"]),
                          starter)
    ddpm = build_configs(GenerationSettings().with_assignments(["sampler.method=ddpm"]), starter)
    assert ddpm.sampler.method == "ddpm"        # the quality's steps are no request: DDPM runs every step


def test_clean_up_off(starter):
    cfg = build_configs(GenerationSettings(clean_up=False), starter)
    assert cfg.cleanup == dataclasses.replace(starter.config.cleanup, enabled=False)


def test_limits_overrides(starter):
    s = GenerationSettings().with_assignments(["limits.max_minutes=2", "limits.max_variations=3"])
    limits = s.limits()
    assert limits.max_minutes == 2.0 and isinstance(limits.max_minutes, float) and limits.max_variations == 3
    assert build_configs(s, starter).limits == limits
    with pytest.raises(InputError, match="limits.max_minutes must be a positive number"):
        GenerationSettings().with_assignments(["limits.max_minutes=-1"]).limits()
    with pytest.raises(ConfigError, match="limits has no key 'minutes'"):
        GenerationSettings().with_assignments(["limits.minutes=2"])


def test_window_batch_caps_and_changes_nothing_else(starter):
    plain, capped = (build_configs(GenerationSettings(), starter, window_batch=b) for b in (None, 4))
    assert capped.sampler.window_batch == 4
    assert dataclasses.replace(capped.sampler, window_batch=plain.sampler.window_batch) == plain.sampler


def test_toml_file(starter, tmp_path):
    path = tmp_path / "look.toml"
    path.write_text('quality = "balanced"\nseed = 9\nhand_contact = false\n\n'
                    '[sampler]\nrelocation_speed = 0.7\n\n[cleanup]\nsmooth_seconds = 0.0\n')
    s = GenerationSettings.from_toml(path)
    assert (s.quality, s.seed, s.hand_contact) == ("balanced", 9, False)
    cfg = build_configs(s, starter)
    assert (cfg.sampler.method, cfg.sampler.steps) == QUALITIES["balanced"]
    assert cfg.sampler.relocation_speed == 0.7 and cfg.cleanup.smooth_seconds == 0.0
    assert cfg.sampler.contact_guidance == 0.0
    # a --set FILE.toml item reads the same file, later items winning
    same = GenerationSettings().with_assignments([str(path), "seed=1"])
    assert same.quality == "balanced" and same.seed == 1 and same.overrides == s.overrides
    path.write_text("speed = 3\n")
    with pytest.raises(ConfigError, match=r"unknown setting\(s\) \['speed'\]"):
        GenerationSettings.from_toml(path)
    with pytest.raises(ConfigError, match="settings file"):
        GenerationSettings.from_toml(tmp_path / "missing.toml")


def test_make_pipeline_runs_the_built_configs(starter):
    s = GenerationSettings(seed=4, variations=2, device="cpu", quality="balanced")
    pipe = make_pipeline(starter, s)
    cfg = build_configs(s, starter)
    assert pipe.sampler.config == cfg.sampler
    assert (pipe.config.seed, pipe.config.variations, pipe.config.device) == (4, 2, "cpu")
    assert pipe.limits == DEFAULT_LIMITS
