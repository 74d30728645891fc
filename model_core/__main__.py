"""Command line: python -m model_core {bench,train,evaluate,generate,import-official,quality,set-defaults} ..."""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Dispatch on the first word; each subcommand module owns its own arguments and --help.

    Bad input (a config, input file, checkpoint or limit) exits 2 with one line; anything
    unexpected exits 1 with one line, and `--debug` anywhere shows the traceback instead.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] not in COMMANDS:
        parser = argparse.ArgumentParser(prog="python -m model_core", description=__doc__,
                                         epilog="--debug (anywhere): show the traceback of an unexpected error")
        parser.add_argument("command", choices=sorted(COMMANDS), help="what to run")
        parser.parse_args(argv[:1] or ["--help"])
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
    from .bench import main as run
    return run(argv)


def _train(argv: list[str]) -> int:
    from .train import main as run
    return run(argv)


def _evaluate(argv: list[str]) -> int:
    from .evaluate import main as run
    return run(argv)


def _generate(argv: list[str]) -> int:
    from .generate import main as run
    return run(argv)


def _import_official(argv: list[str]) -> int:
    from .official.importer import main as run
    return run(argv)


def _quality(argv: list[str]) -> int:
    from .quality import main as run
    return run(argv)


def _set_defaults(argv: list[str]) -> int:
    from .set_defaults import main as run
    return run(argv)


COMMANDS = {"bench": _bench, "train": _train, "evaluate": _evaluate,
            "generate": _generate, "import-official": _import_official, "quality": _quality,
            "set-defaults": _set_defaults}

if __name__ == "__main__":
    sys.exit(main())
