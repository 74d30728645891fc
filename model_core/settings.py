"""GenerationSettings: what an animator chooses, and the one function that turns it into configs.

The CLI (`generate`), the add-on, the demo and every measurement tool build a
`GenerationSettings` and call `make_pipeline` (or `build_configs`), so all of them run the
same sampler with the same defaults. The settings are the panel's words: a model, a quality
(Fast / Balanced / Best: a sampler and its steps), a seed, variations, the reaction strength,
hand contact, clean up and the device. Everything else keeps the value stored with the
checkpoint (its [sampler] and [cleanup] sections) unless an override names it:
`--set sampler.relocation_speed=0.6` on the command line, the add-on's Advanced sub-panel, or
a TOML file of the same keys (`GenerationSettings.from_toml`).
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import CleanupConfig, ConfigError, SamplerConfig, build_section
from .limits import DEFAULT_LIMITS, Limits, check_steps

STARTER = Path(__file__).resolve().parent / "checkpoints" / "remos_cmu_starter.pt"   # model ""

# quality -> (sampler method, denoising steps per stage)
QUALITIES: dict[str, tuple[str, int]] = {
    "fast": ("dpmpp2m", 5),        # DPM-Solver++ 2M: the fewest network calls for a usable reaction
    "balanced": ("dpmpp2m", 10),
    "best": ("ddim", 50),          # the schedule the starter is measured at in the model card
}
DEVICES = ("auto", "cpu", "cuda", "mps")
# sections an override may name, besides the settings' own fields ("seed=3", "threads=4")
OVERRIDE_SECTIONS = ("sampler", "cleanup", "limits")


def _parse_value(text: str) -> Any:
    """A command-line value as TOML reads it (numbers, true/false, "strings"); bare words stay strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


@dataclass(frozen=True)
class GenerationSettings:
    """One generation's choices, shared by the CLI and the add-on (one default each, here)."""

    model: str = ""                          # checkpoint path; "" is the bundled starter
    quality: str = "fast"                    # fast | balanced | best (QUALITIES)
    seed: int = 0
    variations: int = 1
    reaction_strength: float | None = None   # None: the strengths stored with the model
    hand_contact: bool = True                # pull interacting hands together (the model's contact guidance)
    clean_up: bool = True                    # smoothing, bone lengths, floor, planted feet
    device: str = "auto"                     # auto | cpu | cuda | mps
    threads: int = 0                         # torch CPU threads; 0: all physical cores but one
    overrides: tuple[tuple[str, Any], ...] = field(default=())   # ("sampler.steps", 20), ...

    def __post_init__(self) -> None:
        if self.quality not in QUALITIES:
            raise ConfigError(f"quality must be one of {', '.join(QUALITIES)}, got {self.quality!r}")
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.reaction_strength is not None and not 0.0 <= float(self.reaction_strength) <= 10.0:
            raise ConfigError(f"reaction strength must lie in 0-10, got {self.reaction_strength}")
        # seed and variations: Limits.check_seed / check_variations (the run's limits may raise them)
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 0:
            raise ConfigError(f"threads must be a whole number >= 0 (0: all physical cores but one), "
                              f"got {self.threads!r}")
        for key, _ in self.overrides:
            section, _sep, name = key.partition(".")
            if section not in OVERRIDE_SECTIONS or not name:
                raise ConfigError(f"--set {key}: name a setting as SECTION.KEY with SECTION one of "
                                  f"{', '.join(OVERRIDE_SECTIONS)} (e.g. sampler.steps=20), or a setting "
                                  f"of its own ({', '.join(_OWN_FIELDS)})")
            allowed = {f.name for f in dataclasses.fields(_SECTION_TYPES[section])}
            if name not in allowed:
                raise ConfigError(f"--set {key}: {section} has no key {name!r}; its keys: {', '.join(sorted(allowed))}")

    def with_assignments(self, assignments: list[str]) -> "GenerationSettings":
        """These settings with `--set` items applied, in order: `KEY=VALUE` (a setting of its own, e.g.
        threads=4, or SECTION.KEY, e.g. sampler.steps=20) or a FILE.toml of such settings."""
        own, overrides = {}, list(self.overrides)
        for text in assignments:
            key, sep, value = text.partition("=")
            key = key.strip()
            if not sep and key.lower().endswith(".toml"):
                file_own, file_overrides = _toml_settings(key)
                own.update(file_own)
                overrides += file_overrides
                continue
            if not sep or not key:
                raise ConfigError(f"--set {text!r}: write KEY=VALUE (e.g. sampler.steps=20) or a FILE.toml")
            if key in _OWN_FIELDS:
                own[key] = _own_value(key, _parse_value(value.strip()))
            elif key == "overrides" or "." not in key:
                raise ConfigError(f"--set {key}: not a setting; name one of {', '.join(_OWN_FIELDS)} or "
                                  f"SECTION.KEY with SECTION one of {', '.join(OVERRIDE_SECTIONS)}")
            else:
                overrides.append((key, _parse_value(value.strip())))
        return dataclasses.replace(self, **own, overrides=tuple(overrides))

    @classmethod
    def from_toml(cls, path: str | Path) -> "GenerationSettings":
        """Settings from a TOML file: top-level keys are the settings, [sampler]/[cleanup]/[limits] overrides."""
        own, overrides = _toml_settings(path)
        return cls(**own, overrides=tuple(overrides))

    def section_overrides(self, section: str) -> dict[str, Any]:
        """The overrides of one section ({key: value}); later assignments win."""
        return {key.split(".", 1)[1]: value for key, value in self.overrides if key.split(".", 1)[0] == section}

    def limits(self) -> Limits:
        """The resource limits of this run: the defaults with the `limits.*` overrides."""
        return _apply(DEFAULT_LIMITS, "limits", self.section_overrides("limits"))

    def model_path(self) -> Path:
        """The checkpoint file this run loads (`model`, or the bundled starter when it is empty)."""
        return Path(self.model).expanduser() if self.model else STARTER


_OWN_FIELDS = tuple(f.name for f in dataclasses.fields(GenerationSettings) if f.name != "overrides")
_SECTION_TYPES = {"sampler": SamplerConfig, "cleanup": CleanupConfig, "limits": Limits}


def _toml_settings(path: str | Path) -> tuple[dict[str, Any], list[tuple[str, Any]]]:
    """(own settings, overrides) of a settings TOML file; ConfigError names the file and the key."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"settings file {path}: {exc}") from None
    own_keys = [k for k, v in data.items() if not isinstance(v, dict)]
    unknown = sorted(set(own_keys) - set(_OWN_FIELDS))
    if unknown:
        raise ConfigError(f"settings file {path}: unknown setting(s) {unknown}; allowed: {list(_OWN_FIELDS)}, "
                          f"and the tables {list(OVERRIDE_SECTIONS)}")
    own = {k: _own_value(k, data[k]) for k in own_keys}
    overrides = [(f"{section}.{k}", v) for section, table in data.items() if isinstance(table, dict)
                 for k, v in table.items()]
    return own, overrides


def _own_value(key: str, value: Any) -> Any:
    """A settings field's value, type-checked like a config key."""
    default = next(f.default for f in dataclasses.fields(GenerationSettings) if f.name == key)
    if key == "reaction_strength":
        if value in ("model", "none", ""):
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"reaction_strength must be a number (or 'model'), not {value!r}")
        return float(value)
    kind = type(default)
    if kind is bool and not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, not {value!r}")
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{key} must be a whole number, not {value!r}")
    if kind is str and not isinstance(value, str):
        raise ConfigError(f"{key} must be a word, not {value!r}")
    return value


@dataclass(frozen=True)
class GenerationConfigs:
    """What `build_configs` makes: the sampler's, the cleanup's, the run's and the limits."""

    sampler: SamplerConfig
    cleanup: CleanupConfig
    variations: int
    seed: int
    device: str
    limits: Limits


def _apply(base, section: str, values: dict[str, Any]):
    """`base` with `values` replacing its keys, type-checked as a TOML section is."""
    if not values:
        return base
    return build_section(type(base), {**dataclasses.asdict(base), **values}, f"--set {section}")


def build_configs(settings: GenerationSettings, model, *, window_batch: int | None = None) -> GenerationConfigs:
    """The configs one generation runs with: the checkpoint's stored [sampler]/[cleanup], then the
    settings (quality, hand contact, reaction strength, clean up), then the overrides.

    window_batch caps the windows per network call (the add-on keeps each UI tick short on a CPU;
    it changes no result)."""
    method, steps = QUALITIES[settings.quality]
    sampler = dataclasses.replace(model.config.sampler, method=method, steps=steps)
    if not settings.hand_contact:
        sampler = dataclasses.replace(sampler, contact_guidance=0.0, reach_timing=False)
    if settings.reaction_strength is not None:   # the user's strength is the whole reaction's
        sampler = sampler.at_strength(settings.reaction_strength)
    sampler_values = settings.section_overrides("sampler")
    sampler = _apply(sampler, "sampler", sampler_values)
    if "steps" in sampler_values and getattr(model, "objective", "") != "regression":   # asked for by name
        check_steps(sampler.method, sampler.steps, model.schedule.num_steps)
    if window_batch is not None:
        sampler = dataclasses.replace(sampler, window_batch=max(1, min(sampler.window_batch, window_batch)))
    cleanup = dataclasses.replace(model.config.cleanup, enabled=settings.clean_up)
    cleanup = _apply(cleanup, "cleanup", settings.section_overrides("cleanup"))
    return GenerationConfigs(sampler, cleanup, settings.variations, settings.seed, settings.device,
                             settings.limits())


def make_pipeline(model, settings: GenerationSettings | None = None, *, window_batch: int | None = None):
    """The ReactionPipeline that `settings` (default: the product's defaults) ask for on `model`."""
    from .pipeline import PipelineConfig, ReactionPipeline

    settings = settings or GenerationSettings()
    cfg = build_configs(settings, model, window_batch=window_batch)
    return ReactionPipeline(model, cfg.sampler, PipelineConfig(variations=cfg.variations, seed=cfg.seed,
                                                               device=cfg.device), cfg.limits, cleanup=cfg.cleanup)
