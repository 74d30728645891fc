"""Command line: python -m model_core {bench,train,evaluate,generate} ..."""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Dispatch to a subcommand; each subcommand module owns its own arguments."""
    parser = argparse.ArgumentParser(prog="python -m model_core", description=__doc__)
    parser.add_argument("command", choices=sorted(COMMANDS), help="what to run")
    args, rest = parser.parse_known_args(argv)
    return COMMANDS[args.command](rest)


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


COMMANDS = {"bench": _bench, "train": _train, "evaluate": _evaluate,
            "generate": _generate}

if __name__ == "__main__":
    sys.exit(main())
