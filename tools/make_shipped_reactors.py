"""Write tests/core/data/shipped_reactors.npz: the reactors the shipped settings give on the saved cases.

    python tools/make_shipped_reactors.py

Run it only for a change meant to move the product's output (and say why in its commit); the test
tests/core/test_shipped_outputs.py then holds every other change to these arrays.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "core"))

from test_shipped_outputs import REFERENCE, STARTER, _cases  # noqa: E402

from model_core.checkpoint import load_checkpoint  # noqa: E402
from model_core.pipeline import ReactionRequest  # noqa: E402
from model_core.settings import GenerationSettings, make_pipeline  # noqa: E402


def main() -> int:
    """Generate every case at seeds 0 and 1 and save them."""
    model = load_checkpoint(STARTER)
    arrays = {}
    for name, (actor, constraints, clean_up) in _cases().items():
        for seed in (0, 1):
            pipe = make_pipeline(model, GenerationSettings(seed=seed, clean_up=clean_up))
            arrays[f"{name}_seed{seed}"] = pipe(ReactionRequest(actor, 30.0, constraints)).astype(np.float32)
            print(f"{name} seed {seed}", flush=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
