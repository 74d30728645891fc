"""Set a checkpoint's sampler defaults: python -m model_core set-defaults CHECKPOINT --sampler KEY=VALUE ...

A checkpoint stores the sampler settings it was trained with; the CLI starts from them, and
the add-on takes its "Reaction strength" from them unless told otherwise. After calibrating
a model (say `evaluate --reaction-strengths 0.5,0.75,1`), store the better value with it:
the weights are unchanged, the file is rewritten atomically (or written to --out), and the
change is recorded in its metadata (`extra["sampler_defaults"]`).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tomllib
from pathlib import Path

from ..config import ConfigError, SamplerConfig, build_section


def parse_setting(text: str) -> tuple[str, object]:
    """'reaction_strength=0.5' -> ('reaction_strength', 0.5); values are TOML literals (bare words are strings)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--sampler takes KEY=VALUE, not {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.strip(), parsed


def set_sampler_defaults(path: str | Path, values: dict, out: str | Path | None = None) -> Path:
    """Rewrite the checkpoint at `path` (or write `out`) with its sampler settings updated by `values`."""
    from ..checkpoint import load_checkpoint, save_checkpoint

    model = load_checkpoint(path)
    current = dataclasses.asdict(model.config.sampler)
    sampler = build_section(SamplerConfig, current | dict(values), "set-defaults --sampler")
    model.config = dataclasses.replace(model.config, sampler=sampler)
    extra = dict(model.checkpoint_extra)
    extra["sampler_defaults"] = list(extra.get("sampler_defaults", [])) + [
        {k: [current.get(k), v] for k, v in values.items()}]   # [before, after]
    return save_checkpoint(out or path, model, extra)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(prog="python -m model_core set-defaults", description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--sampler", action="append", required=True, metavar="KEY=VALUE",
                   help="a [sampler] setting, e.g. reaction_strength=0.5 (repeatable)")
    p.add_argument("--out", default=None, help="write here instead of rewriting the checkpoint")
    args = p.parse_args(argv)
    values = dict(parse_setting(s) for s in args.sampler)
    written = set_sampler_defaults(args.checkpoint, values, args.out)
    print(f"{written}: sampler " + ", ".join(f"{k} = {v!r}" for k, v in values.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
