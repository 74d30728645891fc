"""Checkpoints: one file with weights, configs, skeleton, fps, window, statistics, version.

Files are written with `torch.save` of plain containers and tensors only and read with
`torch.load(..., weights_only=True)`, so a file carrying pickled code is refused.
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .config import ConfigError, config_from_dict
from .limits import checkpoint_payload_problem
from .model import build_model
from .safe_io import WeightsFileError, atomic_outputs, load_weights_only
from .skeleton import Skeleton

FORMAT = "remos-checkpoint"
VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used; the message says why and what to do."""


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def save_checkpoint(path: str | Path, model: nn.Module, extra: dict | None = None) -> Path:
    """Write the model and everything needed to use it to one file (atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT, "version": VERSION,
        "config": _plain(model.config.to_dict()),
        "skeleton": _plain(model.skeleton.describe()),
        "fps": float(model.fps), "window": int(model.window),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": _plain(extra or {}),
    }
    if getattr(model, "official_specs", None) is not None:  # the released networks' sizes
        payload["official"] = _plain(model.official_specs)
    # a unique temp name beside the file, renamed in only when complete (safe_io's transaction)
    with atomic_outputs([path]) as (handle,):
        torch.save(payload, handle)
    return path


def read_payload(path: str | Path) -> dict:
    """The raw checkpoint dict, validated for format and version (no model built)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist; pick an installed model or "
                              "train one with `python -m model_core train`")
    try:
        payload = load_weights_only(path)
    except WeightsFileError as exc:
        raise CheckpointError({
            "not_zip": f"checkpoint {path} is not a readable ReMoS checkpoint (corrupt, truncated or not a "
                       "torch file); re-download or re-train it",
            "pickled": f"checkpoint {path} contains objects other than weights and plain data (pickled "
                       f"code?) and was refused for safety: {exc.detail}",
            "unreadable": f"checkpoint {path} is not a readable ReMoS checkpoint (corrupt or not a torch "
                          f"file): {exc.detail}",
            "too_large": f"checkpoint {path} cannot be used: {exc.detail}; the file is damaged or not a "
                         "ReMoS checkpoint",
        }[exc.kind]) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is a torch file but not a ReMoS checkpoint (format tag missing)")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {payload.get('version')}, this "
                              f"code reads version {VERSION}; update the add-on or re-export the model")
    problem = checkpoint_payload_problem(payload)
    if problem:
        raise CheckpointError(f"checkpoint {path} cannot be used: {problem}")
    return payload


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu",
                    expect_skeleton: str | Skeleton | None = None) -> nn.Module:
    """Build the model stored in `path`; refuses unsafe, corrupt or mismatched files."""
    payload = read_payload(path)
    try:
        config = config_from_dict(payload["config"], where=f"{path} config")
        skeleton = Skeleton.from_description(payload["skeleton"])
    except (ConfigError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: stored config or skeleton is invalid: {exc}") from None
    if expect_skeleton is not None:
        want = expect_skeleton if isinstance(expect_skeleton, Skeleton) else None
        name = want.name if want else expect_skeleton
        if skeleton.name != name or (want and want.joint_names != skeleton.joint_names):
            raise CheckpointError(f"{path} was trained for skeleton {skeleton.name!r} but "
                                  f"{name!r} is needed; choose a checkpoint for that skeleton")
    _check_declared_model(path, config, skeleton, payload)
    try:
        model = build_model(config, skeleton, payload["fps"], payload["window"], payload.get("official"))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: stored {config.model.family!r} model cannot be built: {exc}") from None
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the stored skeleton/config "
                              f"(a checkpoint from another skeleton?): {str(exc).splitlines()[0]}") from None
    model.checkpoint_extra = payload.get("extra", {})
    model.checkpoint_path = str(path)
    return model.to(device).eval()


def _check_declared_model(path: Path, config, skeleton: Skeleton, payload: dict) -> None:
    """Build the declared model on the meta device (no memory) and refuse it before the real build when
    its weights' names or shapes are not the file's, or it would not fit the memory budget."""
    from .limits import DEFAULT_LIMITS, GIB, model_bytes

    try:
        with torch.device("meta"):
            shell = build_model(config, skeleton, payload["fps"], payload["window"], payload.get("official"))
    except (TypeError, ValueError, RuntimeError, NotImplementedError) as exc:
        raise CheckpointError(f"{path}: stored {config.model.family!r} model cannot be built: {exc}") from None
    state = payload["state_dict"]
    wanted = {k: tuple(v.shape) for k, v in shell.state_dict().items()}
    have = {k: tuple(v.shape) for k, v in state.items()}
    missing = [k for k in wanted if k not in have]
    wrong = [k for k in wanted if k in have and have[k] != wanted[k]]
    if missing or wrong:
        first = missing[0] if missing else f"{wrong[0]} {list(have[wrong[0]])} (the config makes {list(wanted[wrong[0]])})"
        raise CheckpointError(f"{path}: weights do not fit the stored skeleton/config: {len(missing)} missing, "
                              f"{len(wrong)} of another shape, e.g. {first}; the file is damaged or from another "
                              "model") from None
    need = 2 * model_bytes(shell)   # the model, and the loaded weights copied into it
    budget = DEFAULT_LIMITS.memory_budget()
    if need > budget:
        raise CheckpointError(f"{path}: its model needs about {need / GIB:.3g} GiB, over the "
                              f"{budget / GIB:.3g} GiB of memory allowed")


def describe_checkpoint(path: str | Path) -> dict:
    """Skeleton, fps, window, config name and extra metadata without building the model."""
    payload = read_payload(path)
    config = payload["config"]
    return {"skeleton": payload["skeleton"]["name"], "fps": payload["fps"],
            "window": payload["window"], "objective": config["train"]["objective"],
            "family": config["model"].get("family", "remos"),
            # None: no "no actor" memory, so no classifier-free guidance on the actor
            "reaction_strength": (float(config.get("sampler", {}).get("reaction_strength", 1.0))
                                  if config["model"].get("null_actor") else None),
            # the hand stage's own scale where it has one (None: the same)
            "hand_reaction_strength": (config.get("sampler", {}).get("hand_reaction_strength")
                                       if config["model"].get("null_actor") else None),
            "extra": payload.get("extra", {})}
