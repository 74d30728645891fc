"""Command line: python -m model_core {bench,train,evaluate,generate,import-official} ..."""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Dispatch on the first word; each subcommand module owns its own arguments and --help."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        parser = argparse.ArgumentParser(prog="python -m model_core", description=__doc__)
        parser.add_argument("command", choices=sorted(COMMANDS), help="what to run")
        parser.parse_args(argv[:1] or ["--help"])
        return 2
    return COMMANDS[argv[0]](argv[1:])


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


COMMANDS = {"bench": _bench, "train": _train, "evaluate": _evaluate,
            "generate": _generate, "import-official": _import_official}

if __name__ == "__main__":
    sys.exit(main())
