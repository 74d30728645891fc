"""python -m model_core: the ReMoS command line (also installed as the `remos` command)."""
from __future__ import annotations

import argparse
import os
import sys

# subcommand -> what it does (one line each in `python -m model_core --help`)
DESCRIPTIONS = {
    "generate": "generate a reactor for an actor BVH/.npz clip with the add-on's settings",
    "train": "train a model (body stage, then hands) from a config",
    "evaluate": "score a checkpoint against baselines and ablations on held-out windows",
    "quality": "motion-quality table: the product's pipeline on three actors against real motion",
    "interaction": "interaction table: clearance, travel, feet, timing beside held-out actors and real motion",
    "bench": "sampling speed benchmark (seconds and network calls per clip)",
    "set-defaults": "store sampler/cleanup defaults in a checkpoint",
    "import-official": "convert the released ReMoS weights into a checkpoint",
}
EPILOG = """Run `python -m model_core COMMAND --help` for a command's options.
`remos` (installed with the package) is the same program: `remos generate ...`.
Unexpected errors print one line; `--debug` before the command (or REMOS_DEBUG=1) shows
the traceback instead."""


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _top_parser() -> argparse.ArgumentParser:
    width = max(map(len, DESCRIPTIONS))
    listing = "\n".join(f"  {name:<{width}}  {text}" for name, text in DESCRIPTIONS.items())
    parser = _OneLineParser(prog="python -m model_core", description=__doc__ + "\n\ncommands:\n" + listing,
                                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    parser.add_argument("command", choices=list(DESCRIPTIONS), metavar="COMMAND", help="one of the commands above")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Dispatch on the command word; each command module owns its own arguments and --help.

    Bad input (a config, input file, checkpoint or limit) exits 2 with one line; anything
    unexpected exits 1 with one line, and `--debug` before the command (or REMOS_DEBUG=1) shows
    the traceback instead.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = os.environ.get("REMOS_DEBUG", "") not in ("", "0")
    while argv and argv[0] == "--debug":
        debug, argv = True, argv[1:]
    if not argv or argv[0] not in COMMANDS:
        _top_parser().parse_args(argv[:1] or ["--help"])
        return 2
    from .safe_io import committed_outputs
    already = len(committed_outputs())
    try:
        return COMMANDS[argv[0]](argv[1:])
    except KeyboardInterrupt as exc:  # SIGINT, or SIGTERM/SIGHUP while outputs were written
        written = committed_outputs()[already:]
        if written:
            print(f"{argv[0]}: interrupted after every output was written: "
                  + ", ".join(str(p) for p in written), file=sys.stderr)
        else:
            print(f"{argv[0]}: interrupted; outputs are written only when complete, so none was changed",
                  file=sys.stderr)
        return 128 + getattr(exc, "signum", 2)
    except Exception as exc:
        if debug:
            raise
        code, line = _one_line(exc)
        print(f"{argv[0]}: {line}", file=sys.stderr)
        return code


# bad input (exit 2): the errors whose messages say what to fix, by module
_BAD_INPUT = (("config", "ConfigError"), ("limits", "InputError"), ("motion.bvh", "BvhError"),
              ("motion.dataset", "DataError"), ("motion.somof", "SomofError"), ("checkpoint", "CheckpointError"),
              ("pipeline", "PipelineError"), ("generate", "GenerateError"))


def _bad_input_types() -> tuple[type, ...]:
    import importlib

    found = []
    for module, name in _BAD_INPUT:
        try:
            found.append(getattr(importlib.import_module(f"{__package__}.{module}"), name))
        except (ImportError, AttributeError):  # a module that is not there (yet) raises nothing
            pass
    return tuple(found)


def _one_line(exc: Exception) -> tuple[int, str]:
    """(exit code, message) for an exception: 2 for bad input, 1 for anything unexpected."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, _bad_input_types()):
        return 2, f"error: {text}"
    if isinstance(exc, MemoryError):
        return 1, ("error: out of memory; use fewer --variations or a shorter clip "
                   "(rerun with --debug for the traceback)")
    return 1, f"unexpected error: {type(exc).__name__}: {text[:300]} (rerun with --debug for the traceback)"


def _bench(argv: list[str]) -> int:
    from .research.bench import main as run
    return run(argv)


def _train(argv: list[str]) -> int:
    from .research.train import main as run
    return run(argv)


def _evaluate(argv: list[str]) -> int:
    from .research.evaluate import main as run
    return run(argv)


def _generate(argv: list[str]) -> int:
    from .cli.generate import main as run
    return run(argv)


def _import_official(argv: list[str]) -> int:
    from .official.importer import main as run
    return run(argv)


def _quality(argv: list[str]) -> int:
    from .research.quality import main as run
    return run(argv)


def _interaction(argv: list[str]) -> int:
    from .research.interaction_quality import main as run
    return run(argv)


def _set_defaults(argv: list[str]) -> int:
    from .cli.set_defaults import main as run
    return run(argv)


COMMANDS = {"bench": _bench, "train": _train, "evaluate": _evaluate,
            "generate": _generate, "import-official": _import_official, "quality": _quality,
            "interaction": _interaction, "set-defaults": _set_defaults}

if __name__ == "__main__":
    sys.exit(main())
