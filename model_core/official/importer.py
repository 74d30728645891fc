"""`python -m model_core import-official --body BODY.p --hands HAND.p [--args args.args] --out OUT.pt`

Reads the authors' two released denoiser files (`torch.save({'model_pose': state_dict})`)
with `torch.load(weights_only=True)` only, so a file carrying pickled code is refused; infers
each network's width, FFN size, depth and window from its shapes (the heads, which no shape
fixes, from the training `args.args` JSON when given, else 4, and says so); refuses shapes no
released network has; and writes one of our checkpoints: skeleton `remocap`, 20 fps, the
window the positional tables imply, the release's normalization recorded. The result works
wherever a checkpoint does (`generate`, `evaluate`, the add-on's model list).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
from pathlib import Path

import torch

from ..config import RemosConfig, config_from_dict
from ..safe_io import WeightsFileError, load_weights_only
from ..skeleton import preset
from .networks import BODY_JOINTS, HAND_JOINTS, KINDS, OfficialDenoiser, OfficialNetSpec
from .release import CONVERTED_NAME, LICENCE, PROJECT_PAGE

FPS = 20.0                 # the release's data rate (SPEC §4)
DEFAULT_HEADS = 4
# official args.args keys for the heads of each network (SPEC §2)
HEAD_KEYS = {"body": "num_head", "hand": "num_head_hands"}
NORMALIZATION = "actor root per frame subtracted from both people, metres, no rotation, no mean/std"
# wrist-to-wrist distance (m) under which a release contact flag is set at inference (the
# release marks hands whose joints come within 50 mm; wrists of joined hands sit ~0.1-0.2 m apart)
CONTACT_THRESHOLD = 0.25


class OfficialImportError(ValueError):
    """A release file cannot be converted; the message says why and what to do."""


def read_release_file(path: str | Path, role: str) -> dict[str, torch.Tensor]:
    """The state dict in one released `.p` file (or a plain state dict), loaded weights-only."""
    path = Path(path)
    if not path.is_file():
        raise OfficialImportError(f"{role} file {path} does not exist; download the weights from "
                                  f"{PROJECT_PAGE} and give the path of the unzipped .p file")
    try:
        data = load_weights_only(path)
    except WeightsFileError as exc:
        raise OfficialImportError({
            "not_zip": f"{role} file {path} is not a torch zip file (truncated download, or a file saved by "
                       "a very old torch); re-download it",
            "pickled": f"{role} file {path} holds pickled Python objects (code), not only tensors, and was "
                       "refused for safety; the released .p files hold only weights, so this file is not one "
                       f"of them ({exc.detail})",
            "unreadable": f"{role} file {path} cannot be read as a torch file: {exc.detail}",
        }[exc.kind]) from None
    if isinstance(data, dict) and set(data) == {"model_pose"}:
        data = data["model_pose"]
    if not isinstance(data, dict) or not data or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in data.items()):
        raise OfficialImportError(f"{role} file {path} is not a released ReMoS network: expected "
                                  "{'model_pose': state_dict} or a state dict of tensors")
    return dict(data)


def _count(state: dict, pattern: str) -> int:
    found = {int(m.group(1)) for k in state if (m := re.fullmatch(pattern, k))}
    if found != set(range(len(found))):
        raise OfficialImportError(f"layer numbers {sorted(found)} are not 0..n-1")
    return len(found)


def infer_spec(state: dict[str, torch.Tensor], kind: str, heads: int) -> OfficialNetSpec:
    """The network sizes the shapes imply; OfficialImportError if no released network has them."""
    def shape(key):
        if key not in state:
            raise OfficialImportError(f"the {kind} state dict has no {key!r}; it is not a released "
                                      f"ReMoS {kind} network")
        return tuple(state[key].shape)

    d, feats = shape("motion1_pre_proj.weight")
    if feats != 3:
        raise OfficialImportError(f"the {kind} network takes {feats} features per token; released "
                                  "networks take joint xyz (3)")
    ff = shape("temporal_decoder_blocks.0.ffn.linear1.weight")[0]
    layers = _count(state, r"temporal_decoder_blocks\.(\d+)\.sa_block\.norm\.weight")
    encoder = _count(state, r"mot1TransEncoder\.layers\.(\d+)\.norm1\.weight")
    tokens = shape("m1_temporal_pos_encoder.pe")[1]
    per_frame = BODY_JOINTS if kind == "body" else 2 * HAND_JOINTS
    if tokens % per_frame:
        raise OfficialImportError(f"the {kind} positional table has {tokens} tokens, not a whole number of "
                                  f"frames of {per_frame} joints: no released {kind} network has this shape")
    try:
        spec = OfficialNetSpec(kind, d, ff, layers, heads, tokens // per_frame, encoder)
    except ValueError as exc:
        raise OfficialImportError(f"the {kind} network's sizes are not usable: {exc}") from None
    expected = {k: tuple(v.shape) for k, v in OfficialDenoiser(spec).state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    missing, unexpected = sorted(set(expected) - set(got)), sorted(set(got) - set(expected))
    wrong = [f"{k} {got[k]} (expected {expected[k]})" for k in sorted(set(got) & set(expected))
             if got[k] != expected[k]]
    if missing or unexpected or wrong:
        parts = [f"{len(x)} {what}: {x[:3]}" for x, what in ((missing, "missing"), (unexpected, "unexpected"),
                                                            (wrong, "wrong shape")) if x]
        raise OfficialImportError(f"the {kind} state dict does not match a released {kind} network "
                                  f"(d={d}, ff={ff}, {layers} layers): " + "; ".join(parts))
    return spec


def read_args(path: str | Path | None) -> dict:
    """The training argparse JSON (`<name>args.args`), or {} when not given."""
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise OfficialImportError(f"--args {path} is not a readable JSON args file: {exc}") from None
    if not isinstance(data, dict):
        raise OfficialImportError(f"--args {path} must hold a JSON object of training arguments")
    return data


def official_config(body: OfficialNetSpec, diffusion_steps: int = 500) -> RemosConfig:
    """Our config for a converted release: family official, DDPM-500, the release's guidance."""
    return config_from_dict({
        "model": {"family": "official", "d_model": body.latent_dim, "decoder_layers": body.num_layers,
                  "encoder_layers": body.encoder_layers, "heads": body.num_heads, "ffn": body.ff_size,
                  "dropout": body.dropout},
        "diffusion": {"steps": diffusion_steps, "beta_start": 0.1 / diffusion_steps,
                      "beta_end": 10.0 / diffusion_steps, "schedule": "linear"},
        "sampler": {"method": "ddpm", "guidance": 1e-3, "guidance_kind": "official",
                    "contact_threshold": CONTACT_THRESHOLD},
        "data": {"format": "remocap", "skeleton": "remocap", "fps": FPS, "window": body.num_frames},
        "train": {"stages": ["body", "hand"]},
    }, where="official import")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def import_official(body_path: str | Path, hand_path: str | Path, out: str | Path,
                    args_path: str | Path | None = None, log=print, hand_args_path: str | Path | None = None) -> Path:
    """Convert the two released files into one of our checkpoints at `out`; returns its path.

    args_path: the body run's args.args (its `num_head`, `frames`, `diffusion_steps`);
    hand_args_path: the hand run's (its `num_head_hands`), else the hand heads come from args_path.
    """
    from ..checkpoint import save_checkpoint
    from .model import OfficialReMoS

    args = read_args(args_path)
    hand_args = read_args(hand_args_path) if hand_args_path else args
    states = {"body": read_release_file(body_path, "body"), "hand": read_release_file(hand_path, "hands")}
    specs = {}
    for kind in KINDS:
        heads = (args if kind == "body" else hand_args).get(HEAD_KEYS[kind])
        if heads is None:
            heads = DEFAULT_HEADS
            log(f"{kind}: {DEFAULT_HEADS} attention heads assumed (no shape fixes them; pass --args "
                "<name>args.args from the release to read them)")
        if not isinstance(heads, int) or heads < 1:
            raise OfficialImportError(f"--args: {HEAD_KEYS[kind]} must be a positive integer, got {heads!r}")
        specs[kind] = infer_spec(states[kind], kind, heads)
    body, hand = specs["body"], specs["hand"]
    if body.num_frames != hand.num_frames:
        raise OfficialImportError(f"the body network covers {body.num_frames} frames and the hand network "
                                  f"{hand.num_frames}: these two files are not one release")
    frames = args.get("frames", body.num_frames)
    if frames != body.num_frames:
        raise OfficialImportError(f"--args says {frames} frames but the networks' positional tables hold "
                                  f"{body.num_frames}; the args file belongs to another run")
    steps = args.get("diffusion_steps", 500)
    if args.get("noise_schedule", "linear") != "linear" or not isinstance(steps, int) or steps < 2:
        raise OfficialImportError("--args: only the release's linear schedule with an integer number of "
                                  "diffusion_steps is supported")
    skeleton = preset("remocap")
    model = OfficialReMoS(official_config(body, steps), skeleton, FPS, body.num_frames, body, hand)
    for kind in KINDS:
        getattr(model, kind).load_state_dict(states[kind], strict=True)
    for kind, spec in specs.items():
        log(f"{kind}: d={spec.latent_dim}, ff={spec.ff_size}, {spec.num_layers} decoder + "
            f"{spec.encoder_layers} encoder layers, {spec.num_heads} heads, {spec.num_frames} frames")
    extra = {"source": "ReMoS (ECCV 2024) released Lindy Hop weights, converted by import-official",
             "project_page": PROJECT_PAGE, "licence": LICENCE, "normalization": NORMALIZATION,
             "body_file": Path(body_path).name, "hand_file": Path(hand_path).name,
             "body_sha256": _sha256(Path(body_path)), "hand_sha256": _sha256(Path(hand_path)),
             "heads_from": "args.args" if args_path else f"assumed {DEFAULT_HEADS}"}
    return save_checkpoint(out, model, extra)


def release_kind(path: str | Path) -> str:
    """'body' or 'hand' for a released .p file, told from its positional table (27 or 22 joints/frame)."""
    state = read_release_file(path, "release")
    pe = state.get("m1_temporal_pos_encoder.pe")
    tokens = int(pe.shape[1]) if pe is not None and pe.dim() == 3 else 0
    kinds = [k for k, per in (("body", BODY_JOINTS), ("hand", 2 * HAND_JOINTS)) if tokens and tokens % per == 0]
    if len(kinds) != 1:
        raise OfficialImportError(f"{path} is neither a released body nor hand network "
                                  f"(positional table of {tokens} tokens)")
    return kinds[0]


def args_beside(path: str | Path) -> Path | None:
    """The experiment's `<name>args.args` next to a released `<name><epoch>.p`, if it is there."""
    path = Path(path)
    found = sorted(path.parent.glob("*args.args"))
    same = [f for f in found if path.name.startswith(f.name[: -len("args.args")])]
    return (same or (found if len(found) == 1 else [None]))[0]


def install_model(paths: list[str | Path], folder: str | Path, log=print) -> Path:
    """Put a model into a user's model folder: two released .p files (converted, their
    args.args picked up when beside them) or one converted/our own .pt (checked, copied).
    Never overwrites: an existing name gets a numbered suffix."""
    import shutil

    from ..checkpoint import CheckpointError, describe_checkpoint

    paths = [Path(p) for p in paths]
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    def free(name: str) -> Path:
        target, n = folder / name, 2
        while target.exists():
            target, n = folder / f"{Path(name).stem}_{n}{Path(name).suffix}", n + 1
        return target

    if len(paths) == 1 and paths[0].suffix.lower() == ".pt":
        try:
            describe_checkpoint(paths[0])
        except CheckpointError as exc:
            raise OfficialImportError(str(exc)) from None
        target = free(paths[0].name)
        shutil.copyfile(paths[0], target)
        return target
    if len(paths) != 2 or any(p.suffix.lower() != ".p" for p in paths):
        raise OfficialImportError("choose either the two released .p files (body and hands) together, "
                                  "or one converted .pt model")
    kinds = {release_kind(p): p for p in paths}
    if set(kinds) != set(KINDS):
        raise OfficialImportError(f"both files are {next(iter(kinds))} networks; choose one body and one hand .p file")
    body, hand = kinds["body"], kinds["hand"]
    return import_official(body, hand, free(CONVERTED_NAME), args_beside(body), log, args_beside(hand))


def parser() -> argparse.ArgumentParser:
    """The `import-official` arguments."""
    p = argparse.ArgumentParser(prog="python -m model_core import-official",
                                description=__doc__.split("\n\n")[0].strip("`"))
    p.add_argument("--body", required=True, type=Path, help="released body denoiser .p file")
    p.add_argument("--hands", required=True, type=Path, help="released hand denoiser .p file")
    p.add_argument("--args", type=Path, nargs="+", default=None, metavar="ARGS",
                   help="the release's <name>args.args: the body run's, then optionally the hand run's "
                        "(they fix the attention heads)")
    p.add_argument("--out", required=True, type=Path, help="converted checkpoint to write (.pt)")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI entry; exit code 2 with a one-line message for files that cannot be converted."""
    try:
        args = parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    info = lambda msg: print(msg, file=sys.stderr, flush=True)
    try:
        if args.args and len(args.args) > 2:
            raise OfficialImportError("--args takes at most two files (body run, hand run)")
        body_args, hand_args = (args.args + [None])[:2] if args.args else (None, None)
        path = import_official(args.body, args.hands, args.out, body_args, log=info, hand_args_path=hand_args)
    except OfficialImportError as exc:
        print(f"import-official: error: {exc}", file=sys.stderr)
        return 2
    info(LICENCE)
    print(path)
    return 0
