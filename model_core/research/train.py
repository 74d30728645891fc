"""Training: one stage at a time (body, then hands), CPU or GPU, torchrun/DDP ready.

    python -m model_core train --config cmu_starter [--stage body] [--steps N] [--minutes M] [--resume]
    python -m model_core train --config cmu_starter_recipe [--out DIR] [--set SECTION.KEY=VALUE ...]

A recipe (a TOML file with `[[run]]` tables, e.g. `configs/cmu_starter_recipe.toml`, the shipped
starter's) chains runs: each run changes the sections it names, keeps what the runs before it
set and starts from the weights of the run before it; `--set` applies to every run.

Per stage: `train.pretrain_steps` on single-person windows only (`data.solo_root`, the actor
"absent"), then `train.steps` on the pairs with `train.solo_rate` of each batch taken from the
single-person windows and `train.actor_dropout` of the pair windows' actors dropped (so that
sampling can use classifier-free guidance on the actor). `train.pair_trains = "actor"` keeps
the single-person prior through the pair steps (only the actor pathway trains).

Writes `<out_dir>/last.pt` (resumable: model + optimizer + position) every
`checkpoint_every` steps, `<out_dir>/pretrained_<stage>.pt` (the prior alone) where a stage
pretrains and then trains on pairs, and `<out_dir>/final.pt` at the end. Progress lines go
to stderr.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from ..checkpoint import load_checkpoint, read_payload, save_checkpoint
from ..config import (BODY_LAYOUT_FIELDS, CONFIG_DIR, DATA_AUGMENTATIONS, MODEL_REPARAMETRIZATIONS, ConfigError,
                     RemosConfig, config_from_dict, load_config)
from ..model import ReMoS
from ..devices import resolve_device
from ..skeleton import preset


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _distributed() -> tuple[int, int]:
    """(rank, world size); initializes the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    return (torch.distributed.get_rank() if world > 1 else 0), world


def _loader(dataset, batch_size: int, seed: int, world: int, rank: int, shuffle: bool = True):
    if world > 1:
        sampler = torch.utils.data.distributed.DistributedSampler(dataset, world, rank, shuffle=shuffle, seed=seed)
        return DataLoader(dataset, batch_size=batch_size, sampler=sampler, drop_last=shuffle)
    gen = torch.Generator().manual_seed(seed)
    return DataLoader(dataset, batch_size=min(batch_size, len(dataset)), shuffle=shuffle,
                      generator=gen, drop_last=shuffle and len(dataset) >= batch_size)


def _forever(loader):
    epoch = 0
    while True:
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        for batch in loader:
            yield epoch, batch
        epoch += 1


def _to(batch: dict, device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def _mixed(pairs, solo, batch_size: int, rate: float, seed: int):
    """Endless batches with a Binomial(batch, rate) share of solo windows (rate 1: solo only)."""
    from torch.utils.data import default_collate
    gen = torch.Generator().manual_seed(seed)
    while True:
        n_solo = int(torch.distributions.Binomial(batch_size, torch.tensor(rate)).sample()) if 0 < rate < 1 \
            else (batch_size if rate >= 1 else 0)
        items = [pairs[int(i)] for i in torch.randint(len(pairs), (batch_size - n_solo,), generator=gen)] if pairs else []
        items += [solo[int(i)] for i in torch.randint(len(solo), (n_solo,), generator=gen)]
        yield 0, default_collate(items)


def _drop_actors(batch: dict, share: float) -> dict:
    """Mark a random `share` of the windows as having no actor (classifier-free dropout)."""
    if share <= 0 or "actor_present" not in batch:
        return batch
    keep = (torch.rand(batch["actor_present"].shape) >= share).to(batch["actor_present"].dtype)
    return {**batch, "actor_present": batch["actor_present"] * keep}


@torch.no_grad()
def validation_loss(model: ReMoS, stage: str, dataset, device, batch_size: int = 64, seed: int = 1234) -> float:
    """Mean loss of one stage over a dataset with fixed noise (comparable across calls)."""
    if dataset is None or len(dataset) == 0:
        return float("nan")
    model.eval()
    gen = torch.Generator(device=device).manual_seed(seed)
    total, count = 0.0, 0
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        batch = _to(batch, device)
        loss, _ = model.stage_loss(stage, batch, epoch=10 ** 9, generator=gen)
        n = batch["actor_body"].shape[0]
        total, count = total + float(loss) * n, count + n
    model.train()
    return total / max(count, 1)


def with_lineage(info: dict, source: str, source_train: dict) -> dict:
    """A fine-tuning run's training record: the source's stages carried over (this run's
    stages replace theirs as they finish) and the source's own record under fine_tuned_from."""
    return {**info, "stages": dict(source_train.get("stages", {})),
            "fine_tuned_from": {"path": str(source), "train": source_train}}


def _weights_from(path: Path, config: RemosConfig, device, verb: str, fine_tune: bool = False) -> ReMoS:
    """A model of `config` carrying the weights and statistics of checkpoint `path`.

    The checkpoint's [model], [diffusion] and [data] must equal the config's (training,
    sampler and loss options, the data's augmentations and, for a fine-tune, the model's
    output parametrization may change).
    """
    if not path.exists():
        raise ValueError(f"cannot {verb} {path}: no such checkpoint")
    stored = load_checkpoint(path, device)
    for section in ("model", "diffusion", "data"):
        mine, theirs = getattr(config, section), getattr(stored.config, section)
        if section == "data":
            mine = dataclasses.replace(mine, **{f: getattr(theirs, f) for f in DATA_AUGMENTATIONS})
        if section == "model" and fine_tune:
            mine = dataclasses.replace(mine, **{f: getattr(theirs, f) for f in MODEL_REPARAMETRIZATIONS})
        if mine != theirs:
            raise ValueError(f"cannot {verb} {path}: its [{section}] differs from the config "
                             "given now; use the original config's sections or start a new out_dir")
    model = ReMoS.from_config(config, stored.skeleton).to(device)
    model.load_state_dict(stored.state_dict())
    return model


def _fitted_stats(model: ReMoS, train_set, solo_train, skeleton) -> tuple:
    """Body and hand statistics over the training windows (pair and single-person), in the model's layout."""
    from ..motion.dataset import stats_from_samples

    parts = [train_set.stat_samples()] + ([solo_train.stat_samples()] if solo_train else [])
    return stats_from_samples(parts, skeleton, lambda b: model.network_layout("body", b))


def train(config: RemosConfig, stages: tuple[str, ...] | None = None, resume: bool = False,
          steps: int | None = None, out_dir: str | None = None) -> Path:
    """Train the configured stages; returns the path of the final checkpoint."""
    from ..motion.dataset import build_datasets, solo_datasets

    tcfg = config.train
    stages = tuple(stages or tcfg.stages)
    steps = steps or tcfg.steps
    out = Path(out_dir or tcfg.out_dir)
    rank, world = _distributed()
    device = resolve_device(tcfg.device)
    if world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    torch.manual_seed(tcfg.seed + rank)
    skeleton = preset(config.data.skeleton)
    train_set, val_set = build_datasets(config.data, skeleton)
    if len(train_set) == 0:
        raise ValueError(f"no training windows from {config.data.root}; check data.root/window/holdout")
    solo_train = solo_val = None
    if config.data.solo_root:
        if not config.model.null_actor:
            raise ValueError("single-person training data (data.solo_root) needs model.null_actor = true")
        solo_train, solo_val = solo_datasets(config.data, skeleton)
        _log(f"{solo_train.summary()}; {solo_val.summary()}")
    elif tcfg.pretrain_steps or tcfg.solo_rate:
        raise ValueError("train.pretrain_steps / train.solo_rate need data.solo_root")
    if tcfg.actor_dropout and not config.model.null_actor:
        raise ValueError("train.actor_dropout needs model.null_actor = true")
    if skeleton.num_hand == 0:
        stages = tuple(s for s in stages if s == "body")
    if world > 1 and tcfg.time_budget_minutes:
        raise ValueError("train.time_budget_minutes is for one process: under torchrun each rank's "
                         "clock could end a phase on a different step; set a step count instead")
    last = out / "last.pt"
    state = {"stage_index": 0, "step": 0}
    if resume and last.exists():
        # weights and position from the checkpoint, options from the config given now: the
        # model, diffusion and data sections must match, training/sampler/loss may change
        model = _weights_from(last, config, device, "resume")
        state = read_payload(last)["extra"].get("resume", state)
        _log(f"resumed from {last}: stage {stages[state['stage_index']] if state['stage_index'] < len(stages) else 'done'}, step {state['step']}")
    elif tcfg.init_from:
        model = _weights_from(Path(tcfg.init_from), config, device, "fine-tune from", fine_tune=True)
        _log(f"fine-tuning from {tcfg.init_from}")
        before = load_checkpoint(tcfg.init_from).config.model
        changed = [f for f in BODY_LAYOUT_FIELDS if getattr(before, f) != getattr(config.model, f)]
        if changed:
            # the body's layout changed: its statistics are refitted in the new one (hands keep theirs)
            body_stats, _ = _fitted_stats(model, train_set, solo_train, skeleton)
            model.set_stats(body_stats, None)
            _log(f"body statistics refitted for model.{', model.'.join(changed)}")
    else:
        model = ReMoS.from_config(config, skeleton).to(device)
        model.set_stats(*_fitted_stats(model, train_set, solo_train, skeleton))
    model.train()
    loader = _loader(train_set, tcfg.batch_size, tcfg.seed, world, rank)
    steps_per_epoch = max(len(loader), 1)
    total = tcfg.pretrain_steps + steps
    seen_windows = len(train_set) + (len(solo_train) if solo_train else 0)
    info = {"data": dataclasses.asdict(config.data), "train_windows": len(train_set),
            "val_windows": len(val_set) if val_set is not None else 0, "stages": {},
            "solo_train_windows": len(solo_train) if solo_train else 0,
            "solo_val_windows": len(solo_val) if solo_val else 0,
            "pretrain_steps": tcfg.pretrain_steps}
    if tcfg.init_from and Path(tcfg.init_from).exists():
        info = with_lineage(info, tcfg.init_from, read_payload(tcfg.init_from)["extra"].get("train", {}))
    started = time.time()
    for si in range(state["stage_index"], len(stages)):
        stage = stages[si]
        net = model.stage_network(stage)
        params = [p for p in model.stage_parameters(stage) if p.requires_grad]
        opt = torch.optim.Adam(params, lr=tcfg.lr)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=tcfg.lr_step_epochs * steps_per_epoch,
                                                gamma=tcfg.lr_gamma)
        first = state["step"] if si == state["stage_index"] else 0
        if first and "optimizer" in state:
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["lr_scheduler"])
        ddp = torch.nn.parallel.DistributedDataParallel(net) if world > 1 else None
        prior_only = _prior_parameters(model, stage) if tcfg.pair_trains == "actor" else []
        stage_start, window_loss, window_terms, seen, ran = time.time(), 0.0, {}, 0, 0
        if solo_train is not None:
            pretrain = _mixed(None, solo_train, tcfg.batch_size, 1.0, tcfg.seed + rank)
            batches = _mixed(train_set, solo_train, tcfg.batch_size, tcfg.solo_rate, tcfg.seed + 1 + rank)
        else:
            pretrain, batches = None, _forever(loader)
        val = float("nan")
        clock = PhaseClock(tcfg.time_budget_minutes * 60, tcfg.pretrain_steps, total, len(stages))
        step = first - 1
        while step + 1 < total:
            step = clock.next_step(step + 1)
            if prior_only and step == max(first, tcfg.pretrain_steps):
                # the pair steps keep the single-person prior: only the actor pathway learns
                for p in prior_only:
                    p.requires_grad_(False)
                if world > 1:  # DDP's reducer must see the new set of trained parameters
                    ddp = torch.nn.parallel.DistributedDataParallel(net)
            _, batch = next(pretrain if step < tcfg.pretrain_steps else batches)
            batch = _drop_actors(batch, tcfg.actor_dropout if step >= tcfg.pretrain_steps else 0.0)
            epoch = (step * tcfg.batch_size * world) // max(seen_windows, 1)
            loss, terms = model.stage_loss(stage, _to(batch, device), epoch=epoch, net=ddp)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tcfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_([p for p in params if p.grad is not None], tcfg.grad_clip)
            opt.step()
            sched.step()
            window_loss += float(loss.detach())
            seen, ran = seen + 1, ran + 1
            for k, v in terms.items():
                window_terms[k] = window_terms.get(k, 0.0) + v
            done = step + 1
            if rank == 0 and (done % tcfg.log_every == 0 or done == total):
                rate = ran / max(time.time() - stage_start, 1e-9)   # steps run (a time budget skips some)
                eta = (total - done) / max(rate, 1e-9)
                parts = " ".join(f"{k}={v / seen:.4f}" for k, v in window_terms.items())
                _log(f"[{stage}] step {done}/{total} loss={window_loss / seen:.4f} {parts} "
                     f"lr={sched.get_last_lr()[0]:.2e} {rate:.1f} it/s eta {eta / 60:.1f} min")
                window_loss, window_terms, seen = 0.0, {}, 0
            if rank == 0 and val_set is not None and (done % tcfg.validate_every == 0 or done == total):
                val = validation_loss(model, stage, val_set, device)
                solo = f" solo={validation_loss(model, stage, solo_val, device):.4f}" if solo_val else ""
                _log(f"[{stage}] step {done} validation loss={val:.4f}{solo}")
            if rank == 0 and solo_train is not None and done == tcfg.pretrain_steps < total:
                # the single-person prior alone, for evaluation or other pair phases
                save_checkpoint(out / f"pretrained_{stage}.pt", model, {"train": info})
            if rank == 0 and (done % tcfg.checkpoint_every == 0 or done == total):
                resume_state = {"stage_index": si, "step": done, "optimizer": opt.state_dict(),
                                "lr_scheduler": sched.state_dict()}
                if done == total:
                    resume_state = {"stage_index": si + 1, "step": 0}
                save_checkpoint(last, model, {"resume": resume_state, "train": info})
        for p in prior_only:
            p.requires_grad_(True)
        info["stages"][stage] = {"steps": total, "seconds": round(time.time() - stage_start, 1),
                                 "final_validation_loss": val, "fine_tuned": bool(tcfg.init_from),
                                 "pair_trains": tcfg.pair_trains,
                                 **({"budget_stops": clock.stops} if clock.stops else {})}
        state = {"stage_index": si + 1, "step": 0}
    info["seconds"] = round(time.time() - started, 1)
    info["device"] = str(device)
    final = out / "final.pt"
    if rank == 0:
        save_checkpoint(final, model, {"train": info})
        _log(f"wrote {final} ({info['seconds']} s)")
    if world > 1:
        torch.distributed.destroy_process_group()
    return final


class PhaseClock:
    """Ends a stage's phases early when their share of `train.time_budget_minutes` is spent.

    A stage has up to two phases: single-person pretraining [0, pretrain) and the pair steps
    [pretrain, total). Each gets budget * its steps / (stages * total). When a phase's share is
    spent, the next step becomes the phase's last, so the end-of-phase saves run as usual;
    a phase always runs its first step.
    """

    def __init__(self, budget_s: float, pretrain: int, total: int, stages: int):
        self.budget_s, self.pretrain, self.total, self.stages = budget_s, pretrain, total, max(stages, 1)
        self.phase, self.started, self.first = None, 0.0, 0
        self.stops: list[dict] = []   # where a phase was cut short: {"phase", "at_step", "of"}

    def next_step(self, step: int) -> int:
        """The step to run after step - 1: `step`, or its phase's last step once the phase's time is up."""
        phase = 0 if step < self.pretrain else 1
        if phase != self.phase:
            self.phase, self.started, self.first = phase, time.time(), step
        if self.budget_s <= 0:
            return step
        end = self.pretrain if phase == 0 else self.total
        steps = self.pretrain if phase == 0 else self.total - self.pretrain
        share = self.budget_s * steps / (self.stages * self.total)
        if self.first < step < end - 1 and time.time() - self.started > share:
            self.stops.append({"phase": "single-person" if phase == 0 else "pair", "at_step": step, "of": end})
            _log(f"time budget: this phase's {share / 60:.1f} min are spent after {step} steps; it ends with step {end}")
            return end - 1
        return step


def _prior_parameters(model, stage: str) -> list[torch.nn.Parameter]:
    """The stage's parameters outside its actor pathway (frozen by `pair_trains = "actor"`)."""
    if not hasattr(model.stage_network(stage), "actor_parameters"):
        raise ValueError(f"train.pair_trains = 'actor' needs a ReMoS stage network; {stage!r} has "
                         f"{type(model.stage_network(stage)).__name__}")
    actor = {id(p) for p in model.stage_parameters(stage, "actor")}
    return [p for p in model.stage_parameters(stage) if id(p) not in actor and p.requires_grad]


@dataclass(frozen=True)
class RecipeRun:
    """One training run of a recipe: its name and its whole config (out_dir and init_from unset)."""

    name: str
    config: RemosConfig


def _merged(base: dict, over: dict) -> dict:
    """`base` with `over`'s keys replacing its own, tables merged key by key."""
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _config_path(name_or_path: str | Path) -> Path:
    """A config name ('cmu_starter_recipe') or a TOML path -> the file."""
    path = Path(name_or_path)
    return CONFIG_DIR / f"{name_or_path}.toml" if not path.suffix else path


def is_recipe(name_or_path: str | Path) -> bool:
    """Whether the config file holds `[[run]]` tables (a recipe) rather than one config."""
    path = _config_path(name_or_path)
    try:
        return "run" in tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False   # load_config reports what is wrong with it


def load_recipe(name_or_path: str | Path, assignments: dict[str, dict[str, Any]] | None = None) -> list[RecipeRun]:
    """The runs of a recipe, each with its cumulative config; `assignments` ({section: {key: value}}) apply to all."""
    path = _config_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"recipe {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"recipe {path}: not valid TOML: {exc}") from None
    runs = data.pop("run", None)
    if not isinstance(runs, list) or not runs or not all(isinstance(r, dict) for r in runs):
        raise ConfigError(f"recipe {path}: needs one or more [[run]] tables")
    base = data.pop("base", None)
    current: dict = {}
    if base is not None:
        beside = path.parent / str(base)
        current = load_config(beside if beside.suffix and beside.exists() else base).to_dict()
    current = _merged(current, data)
    out, names = [], set()
    for index, run in enumerate(runs, 1):
        run = dict(run)
        name = run.pop("name", None)
        if not isinstance(name, str) or not name or "/" in name or name in names:
            raise ConfigError(f"recipe {path}: run {index} needs a name of its own (a folder name)")
        names.add(name)
        if "init_from" in run.get("train", {}) or "out_dir" in run.get("train", {}):
            raise ConfigError(f"recipe {path}: run {name!r} sets train.init_from/out_dir; a recipe chains its "
                              "runs itself (each starts from the one before it, in <out>/<name>)")
        current = _merged(current, run)
        settings = _merged(current, assignments or {})
        out.append(RecipeRun(name, config_from_dict(settings, where=f"{path} run {name!r}")))
    return out


def train_recipe(runs: list[RecipeRun], out_dir: str | Path, resume: bool = False) -> Path:
    """Train the runs in order, each from the one before it; a run whose final.pt exists is kept."""
    previous = ""
    for index, run in enumerate(runs, 1):
        out = Path(out_dir) / run.name
        final = out / "final.pt"
        if final.exists():
            _log(f"== recipe run {index}/{len(runs)} {run.name}: {final} exists, kept")
        else:
            _log(f"== recipe run {index}/{len(runs)} {run.name}" + (f", from {previous}" if previous else ""))
            config = dataclasses.replace(run.config, train=dataclasses.replace(
                run.config.train, init_from=previous, out_dir=str(out)))
            final = train(config, resume=resume and (out / "last.pt").exists())
        previous = str(final)
    return Path(previous)


def _assignments(texts: list[str]) -> dict[str, dict[str, Any]]:
    """`--set SECTION.KEY=VALUE` texts -> {section: {key: value}} (values read as TOML)."""
    out: dict[str, dict[str, Any]] = {}
    for text in texts:
        key, sep, value = text.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise ConfigError(f"--set {text!r}: write SECTION.KEY=VALUE, e.g. train.steps=10")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        out.setdefault(section, {})[name] = parsed
    return out


def main(argv: list[str]) -> int:
    """CLI entry: python -m model_core train --config NAME_OR_TOML [...]."""
    p = argparse.ArgumentParser(prog="python -m model_core train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, help="shipped config or recipe name, or a TOML file")
    p.add_argument("--stage", choices=["body", "hand"], help="train only this stage (not for a recipe)")
    p.add_argument("--steps", type=int, help="override train.steps (per stage)")
    p.add_argument("--out", help="override train.out_dir (a recipe: the folder of its runs)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/last.pt")
    p.add_argument("--minutes", type=float, help="override train.time_budget_minutes (0 = no budget)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config key (every run of a recipe), e.g. train.pretrain_steps=10")
    args = p.parse_args(argv)
    assignments = _assignments(args.set)
    if args.steps is not None:
        assignments.setdefault("train", {})["steps"] = args.steps
    if args.minutes is not None:
        assignments.setdefault("train", {})["time_budget_minutes"] = args.minutes
    if is_recipe(args.config):
        if args.stage:
            raise ConfigError("--stage is for one config; a recipe's runs name their own stages")
        runs = load_recipe(args.config, assignments)
        final = train_recipe(runs, args.out or f"runs/{_config_path(args.config).stem}", resume=args.resume)
        _log(f"recipe done: {final}")
        return 0
    config = load_config(args.config)
    if assignments:
        config = config_from_dict(_merged(config.to_dict(), assignments), where="--set")
    train(config, stages=(args.stage,) if args.stage else None, resume=args.resume, out_dir=args.out)
    return 0
