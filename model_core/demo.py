"""The demo (README's first command). Completed by the add-on and starter-model issues."""
from __future__ import annotations


def main(argv: list[str]) -> int:
    """Run the demo."""
    print("ReMoS demo: the scene-building demo arrives with the add-on issue; "
          "run `make bench` to see the model core at work.")
    return 0
