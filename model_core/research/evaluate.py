"""`python -m model_core evaluate`: ReMoS against baselines and ablations on held-out windows.

Only the validation split of `build_datasets` is evaluated; the feature encoder, the
nearest-neighbour bank and the mean pose come from the training split. Body metrics are
computed on the body joints in the actor-root frame of each window (the normalized space),
hand MPJPE on the wrist-relative hand joints, hand contact on the window reassembled with an
identity frame; foot sliding needs the world trajectory and uses each window's frame
(`origin`/`yaw`, recovered from the dataset's `world_window`), or says it could not.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from . import metrics as M
from .baselines import NearestNeighbour, Predictor, StaticMeanPose, identity_frame
from ..config import ConfigError, DataConfig, build_section, load_config
from .features import VERSION as FEATURES_VERSION
from .features import FeatureConfig, FeatureEncoder, dataset_arrays, train_feature_encoder
from ..normalization import WindowFrame, to_model, to_world, window_frame
from ..settings import GenerationSettings, make_pipeline
from ..skeleton import Skeleton


@dataclass(frozen=True)
class EvalConfig:
    """Options of one evaluation (CLI flags override these defaults)."""

    samples: int = 5                   # K generated samples per actor window (paper: 5)
    ddim_steps: int = 50
    ablation_method: str = "ddim"      # sampler for ablation rows and "w/o spatial guidance"
    skip_ddpm: bool = False            # leave out the (slow) DDPM row
    max_windows: int = 0               # 0: every validation window; else an evenly spaced subset
    seed: int = 0
    diversity_pairs: int = 300         # S_d as in MDM (capped at half the set)
    diversity_repeats: int = 10
    contact_threshold: float = 0.15    # m: GT hand contact when the nearest hand joints are closer
    foot_height: float = 0.05          # m above the foot joint's lowest point in the window
    foot_speed: float = 0.01           # m/frame: slower counts as a planted foot
    feature_steps: int = 1500
    device: str = "auto"
    reaction_strengths: tuple[float, ...] = ()   # one more ReMoS row (DDIM) per classifier-free scale w

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ConfigError("evaluate: samples must be at least 1")
        if self.ablation_method not in ("ddpm", "ddim"):
            raise ConfigError(f"evaluate: ablation sampler must be 'ddpm' or 'ddim', not {self.ablation_method!r}")
        if self.max_windows < 0 or self.ddim_steps < 1 or self.feature_steps < 1:
            raise ConfigError("evaluate: max_windows >= 0, ddim_steps >= 1 and feature_steps >= 1 are required")
        if any(not 0.0 <= w <= 10.0 for w in self.reaction_strengths):
            raise ConfigError("evaluate: reaction strengths must be in [0, 10] (1 = plain conditional)")


COLUMNS = (  # key, header, format
    ("mpjpe", "MPJPE body (mm) ↓", ".1f"), ("mpjve", "MPJVE body (mm/frame) ↓", ".2f"),
    ("mpjpe_hands", "MPJPE hands (mm) ↓", ".1f"),
    ("fid_body", "FID body ↓", ".3f"), ("fid_hands", "FID hands ↓", ".3f"),
    ("diversity", "Div →", ".3f"), ("multimodality", "MModality ↑", ".3f"),
    ("foot_sliding", "foot sliding (mm/frame) ↓", ".2f"),
    ("bone_error", "bone-length err (mm) ↓", ".1f"), ("bone_std", "bone-length std (mm) ↓", ".1f"),
    ("root_step_max", "root step max (mm)", ".1f"), ("root_step_p99", "root step p99 (mm)", ".1f"),
    ("joint_step_max", "joint step max (mm)", ".1f"), ("joint_step_p99", "joint step p99 (mm)", ".1f"),
    ("acceleration", "jitter: mean accel (mm/frame²) ↓", ".2f"),
    ("floor_max_depth", "under floor max (mm) ↓", ".1f"),
    ("hand_contact", "hand-contact dist (mm) ↓", ".1f"), ("windows", "windows", "d"),
    ("seconds_per_window", "s/window (K samples, median)", ".2f"),
)

ABLATION_NAMES = {"no_diffusion": "w/o diffusion", "no_cost": "w/o CoST-XA",
                  "no_cost_xa": "w/o CoST-XA", "no_reaction": "w/o reaction loss",
                  "no_reaction_loss": "w/o reaction loss"}


@dataclass
class Report:
    """Rows of metrics plus the notes needed to read them honestly."""

    rows: list[tuple[str, dict]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def row(self, name: str) -> dict:
        """Metrics of one row by name."""
        for n, r in self.rows:
            if n == name:
                return r
        raise KeyError(f"no row {name!r}; rows are {[n for n, _ in self.rows]}")

    def table(self) -> str:
        """The markdown table."""
        lines = ["| method | " + " | ".join(h for _, h, _ in COLUMNS) + " |",
                 "|---|" + "---:|" * len(COLUMNS)]
        for name, r in self.rows:
            lines.append(f"| {name} | " + " | ".join(_cell(r, k, f) for k, _, f in COLUMNS) + " |")
        return "\n".join(lines)

    def markdown(self) -> str:
        """Table, settings and notes as a markdown section."""
        meta = "\n".join(f"- {k}: {v}" for k, v in self.meta.items())
        notes = "\n".join(f"- {n}" for n in self.notes)
        return f"{self.table()}\n\nSettings:\n{meta}\n\nNotes:\n{notes}\n"

    def to_dict(self) -> dict:
        """Plain data (NaN -> None) for --json."""
        clean = lambda v: None if isinstance(v, float) and not np.isfinite(v) else v
        return {"rows": [{"method": n, **{k: clean(v) for k, v in r.items()}} for n, r in self.rows],
                "notes": self.notes, "meta": self.meta}


def _cell(row: dict, key: str, fmt: str) -> str:
    v = row.get(key)
    if key == "foot_sliding" and v is not None and row.get("foot_contact_fraction") is not None:
        shown = "–" if not np.isfinite(v) else format(v, fmt)
        frac = row["foot_contact_fraction"]
        pct = "<1" if 0 < frac < 0.01 else f"{100 * frac:.0f}"
        return f"{shown} ({pct}% contact)"
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if key == "multimodality":
        hw = row.get("multimodality_ci")
        return f"{v:.3f} ± {hw:.3f}" if hw is not None and np.isfinite(hw) else f"{v:.3f}"
    return format(v, fmt)


# ---- core -------------------------------------------------------------------------------
def hand_set(skeleton: Skeleton) -> np.ndarray:
    """Full-array indices of the joints used for hand contact: both wrists plus the hand joints."""
    return np.concatenate([skeleton.indices([skeleton.left_wrist, skeleton.right_wrist]),
                           skeleton.hand_indices]).astype(np.int64)


def _assemble(body: np.ndarray, hands: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Normalized (..., N, J_B, 3) + (..., N, J_H, 3) -> full joints in the actor-root frame."""
    return to_world(body, hands, identity_frame(body.shape[-3]), skeleton)


def _world(full: np.ndarray, origins: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Actor-root-frame joints (W, [K,] N, J, 3) -> world, undoing each window's rotation and origin."""
    out = np.empty_like(full)
    for w in range(full.shape[0]):
        rot = WindowFrame(origins[w], float(yaws[w])).rotation
        out[w] = full[w] @ rot + origins[w][:, None, :]
    return out


def plain_windows(dataset, skeleton: Skeleton) -> dict[str, np.ndarray]:
    """Un-augmented normalized windows plus each window's frame (`origin` (W, N, 3), `yaw` (W,)).

    Uses the dataset's `world_window(i)` (un-augmented world positions) when it has one, so
    world trajectories (foot sliding) can be recovered; otherwise stacks the items as they are.
    """
    if not hasattr(dataset, "world_window"):
        return dataset_arrays(dataset)
    out: dict[str, list] = {k: [] for k in ("actor_body", "actor_hands", "reactor_body",
                                            "reactor_hands", "origin", "yaw")}
    # the dataset's own window frame (its data.origin), so these windows are exactly its items
    origin = getattr(getattr(dataset, "cfg", None), "origin", "per_frame")
    for i in range(len(dataset)):
        actor, reactor = dataset.world_window(i)
        frame = window_frame(actor, skeleton, origin)
        for prefix, person in (("actor", actor), ("reactor", reactor)):
            body, hands = to_model(person, frame, skeleton)
            out[f"{prefix}_body"].append(body)
            out[f"{prefix}_hands"].append(hands)
        out["origin"].append(frame.origin)
        out["yaw"].append(frame.yaw)
    if not out["yaw"]:
        raise ValueError("the dataset has no windows")
    return {k: np.asarray(v, np.float64 if k in ("origin", "yaw") else np.float32) for k, v in out.items()}


class PipelinePredictor:
    """A checkpoint driven by the product's ReactionPipeline (resampling, the sampler and its
    repairs, the cleanup): each window is put back into the world by its frame, generated and
    normalized back. make(seed, variations) builds the pipeline of one window."""

    takes_frame = True  # predict() accepts the window's world frame

    def __init__(self, model, make: Callable[[int, int], object], label: str | None = None):
        from .baselines import trained_stages

        self.model, self.skeleton, self._make = model, model.skeleton, make
        probe = make(0, 1)
        self.sampler, self.config = probe.sampler, probe.sampler.config
        self.stochastic = model.objective != "regression"
        self.hands = model.hand is not None and "hand" in trained_stages(model)
        self._label = label

    @property
    def label(self) -> str:
        """How this predictor samples, e.g. 'DPMPP2M-5' or 'one forward pass'."""
        if self._label:
            return self._label
        if not self.stochastic:
            return "one forward pass"
        return f"{self.config.method.upper()}-{self.sampler.steps_per_stage()}"

    def predict(self, actor_body, actor_hands, samples=1, seed=0, frame: WindowFrame | None = None):
        """K pipeline variations for the window (seeded), in normalized model space."""
        from ..pipeline import ReactionRequest

        skel = self.skeleton
        a_body = np.asarray(actor_body, np.float32).reshape(-1, skel.num_body, 3)
        a_hands = np.asarray(actor_hands, np.float32).reshape(a_body.shape[0], skel.num_hand, 3)
        frame = frame or identity_frame(a_body.shape[0])
        actor_world = to_world(a_body, a_hands, frame, skel)
        pipe = self._make(seed, samples if self.stochastic else 1)
        out = np.asarray(pipe(ReactionRequest(actor_world, float(self.model.fps))))
        body, hands = to_model(out, frame, skel)
        if not self.stochastic and samples > 1:
            body, hands = np.repeat(body, samples, axis=0), np.repeat(hands, samples, axis=0)
        return body, hands


def sampler_pipelines(model, sampler, device: str, clean_up: bool = True) -> Callable[[int, int], object]:
    """make(seed, variations) -> a ReactionPipeline of `model` with this SamplerConfig (research rows)."""
    from ..pipeline import PipelineConfig, ReactionPipeline

    cleanup = replace(model.config.cleanup, enabled=clean_up)
    return lambda seed, variations: ReactionPipeline(
        model, sampler, PipelineConfig(variations=variations, seed=seed, device=device), cleanup=cleanup)


def product_pipelines(model, settings: GenerationSettings) -> Callable[[int, int], object]:
    """make(seed, variations) -> the product's pipeline (`make_pipeline`) at these settings."""
    return lambda seed, variations: make_pipeline(model, replace(settings, seed=seed, variations=variations))


def evenly_spaced(total: int, limit: int) -> np.ndarray:
    """`limit` indices spread over range(total) (all of them when limit is 0 or >= total)."""
    if limit <= 0 or limit >= total:
        return np.arange(total)
    return np.unique(np.linspace(0, total - 1, limit).round().astype(np.int64))


def _has_hands(predictor: Predictor) -> bool:
    """Whether a predictor's hand output means anything (False for body-only checkpoints)."""
    return bool(getattr(predictor, "hands", True))


def evaluate(predictors: list[tuple[str, Predictor]], val: dict[str, np.ndarray], skeleton: Skeleton,
             config: EvalConfig, encoders: dict[str, FeatureEncoder],
             log: Callable[[str], None] = lambda s: None) -> Report:
    """Score each predictor on the validation windows `val` (arrays from `plain_windows`).

    Body metrics (MPJPE, MPJVE, bone length, foot sliding) use the body joints in the actor-root
    frame; hand metrics (MPJPE hands, wrist-relative; FID hands; hand contact) are left out for
    predictors whose `hands` attribute is False (checkpoints whose hand stage was not trained).
    """
    cfg = config
    W, N = val["actor_body"].shape[:2]
    if W < 1:
        raise ValueError("no validation windows to evaluate")
    report = Report()
    gt_body, gt_hands = val["reactor_body"], val["reactor_hands"]
    has_world = "origin" in val and "yaw" in val
    feet = skeleton.feet_in_body
    bones = skeleton.body_bones
    hands_idx = hand_set(skeleton)
    actor_hand_joints = _assemble(val["actor_body"], val["actor_hands"], skeleton)[..., hands_idx, :]
    gt_feats = {part: enc.embed(gt_body if part == "body" else gt_hands) for part, enc in encoders.items()}
    rng = lambda: np.random.default_rng(cfg.seed)

    def physical(body: np.ndarray, row: dict) -> None:
        """Foot sliding (world frame) and bone-length std of (W, [K,] N, J_B, 3) body joints."""
        flat = body.reshape(-1, N, skeleton.num_body, 3)
        if has_world:
            k = body.shape[1] if body.ndim == 5 else 1
            world = _world(body.reshape(W, k, N, -1, 3), val["origin"], val["yaw"]).reshape(flat.shape)
            fs = M.foot_sliding(world[:, :, feet], height_threshold=cfg.foot_height,
                                speed_threshold=cfg.foot_speed)
            row["foot_sliding"], row["foot_contact_fraction"] = fs.value, fs.contact_fraction
            motion_steps(world.reshape(W, k, N, -1, 3), row)
        row["bone_std"] = M.bone_length_std(flat, bones)

    root = skeleton.body_names.index(skeleton.root)
    if has_world:
        actor_world = _world(val["actor_body"][:, None], val["origin"], val["yaw"])[:, 0]
        floors = np.stack([M.floor_height(a[:, feet]) for a in actor_world])          # (W, feet)

    def motion_steps(world: np.ndarray, row: dict) -> None:
        """Seam/jitter/floor numbers of world body joints (W, K, N, J_B, 3), next to the GT's."""
        steps = M.frame_steps(world)
        row["root_step_max"] = float(steps[..., root].max() * M.MM)
        row["root_step_p99"] = float(np.percentile(steps[..., root], 99) * M.MM)
        row["joint_step_max"] = float(steps.max() * M.MM)
        row["joint_step_p99"] = float(np.percentile(steps, 99) * M.MM)
        row["acceleration"] = M.mean_acceleration(world)
        row["floor_max_depth"] = max(M.floor_penetration(world[w][..., feet, :], floors[w]).max_depth
                                     for w in range(W))

    def contact(body: np.ndarray, hands: np.ndarray) -> M.HandContact:
        """Nearest reactor-actor hand distance on GT contact frames (pred has a samples axis)."""
        pred = _assemble(body, hands, skeleton)[..., hands_idx, :]
        gt = _assemble(gt_body, gt_hands, skeleton)[:, None][..., hands_idx, :]
        return M.hand_contact_distance(pred, gt, actor_hand_joints[:, None], threshold=cfg.contact_threshold)

    # Ground truth reference row: Diversity (and the physical values of real motion).
    gt_row: dict = {"windows": W}
    if "body" in gt_feats and W >= 2:
        gt_row["diversity"] = M.diversity(gt_feats["body"], cfg.diversity_pairs, rng(), cfg.diversity_repeats).value
    physical(gt_body, gt_row)
    hc = contact(gt_body[:, None], gt_hands[:, None])
    gt_row["hand_contact"], contact_frames = hc.value, hc.frames
    report.rows.append(("GT", gt_row))

    for name, predictor in predictors:
        K = cfg.samples
        pb = np.zeros((W, K) + gt_body.shape[1:], np.float32)
        ph = np.zeros((W, K) + gt_hands.shape[1:], np.float32)
        start, durations = time.perf_counter(), []
        for w in range(W):
            t0 = time.perf_counter()
            world = ({"frame": WindowFrame(val["origin"][w], float(val["yaw"][w]))}
                     if has_world and getattr(predictor, "takes_frame", False) else {})
            pb[w], ph[w] = predictor.predict(val["actor_body"][w], val["actor_hands"][w], samples=K,
                                             seed=cfg.seed + 1000 * w, **world)
            durations.append(time.perf_counter() - t0)
            if W <= 10 or (w + 1) % max(1, W // 10) == 0 or w + 1 == W:
                log(f"[{name}] window {w + 1}/{W} ({time.perf_counter() - start:.1f} s)")
        hands_ok = _has_hands(predictor)
        row = {"windows": W, "seconds_per_window": float(np.median(durations)),
               "mpjpe": M.mpjpe(pb, gt_body[:, None]), "mpjve": M.mpjve(pb, gt_body[:, None]),
               "bone_error": M.bone_length_error(pb, gt_body[:, None], bones)}
        if hands_ok and skeleton.num_hand:
            row["mpjpe_hands"] = M.mpjpe(ph, gt_hands[:, None])
        for part, enc in encoders.items():
            if part == "hands" and not hands_ok:
                continue
            feats = enc.embed((pb if part == "body" else ph).reshape(W * K, N, -1, 3))
            fid = M.frechet_distance(gt_feats[part], feats)
            row[f"fid_{part}"], row[f"fid_{part}_note"] = fid.value, fid.note
            if part == "body":
                row["diversity"] = M.diversity(feats, cfg.diversity_pairs, rng(), cfg.diversity_repeats).value
                if K >= 2:
                    mm = M.multimodality(feats.reshape(W, K, -1))
                    row["multimodality"], row["multimodality_ci"] = mm.mean, mm.half_width
        physical(pb, row)
        if hands_ok or not skeleton.num_hand:
            row["hand_contact"] = contact(pb, ph).value
        report.rows.append((name, row))

    _notes(report, cfg, W, N, contact_frames, has_world, encoders)
    return report


def _notes(report: Report, cfg: EvalConfig, W: int, N: int, contact_frames: int, has_world: bool,
           encoders: dict[str, FeatureEncoder]) -> None:
    notes = report.notes
    notes.append(f"{W} validation windows of {N} frames; K = {cfg.samples} samples per window for every "
                 "method (deterministic methods repeat one result, so their Multimodality is 0). "
                 "MPJPE/MPJVE/bone-length values average over all K samples; body values are over the "
                 "body joints in the actor-root frame of each window, MPJPE hands over the hand joints "
                 "relative to their wrist."
                 + (" '–' in hand columns: that checkpoint's hand stage was not trained (body-only), "
                    "so its hands are not scored." if encoders.get("hands") else ""))
    fid_notes = {r.get("fid_body_note") for _, r in report.rows if r.get("fid_body_note")}
    if fid_notes:
        notes.append("FID/Diversity/Multimodality use a feature encoder trained on the training split "
                     f"(D = {next(iter(encoders.values())).spec.dim}); FID body: {sorted(fid_notes)[0]}. "
                     "With this few windows FID is a coarse, biased estimate: compare rows, not papers.")
    if not encoders.get("hands"):
        notes.append("FID hands: the skeleton has no hand joints.")
    notes.append(f"Diversity is on body features, S_d = min({cfg.diversity_pairs}, half the set), "
                 f"averaged over {cfg.diversity_repeats} random draws; Multimodality is mean ± 95 % CI "
                 "(Student t) over windows.")
    if has_world:
        notes.append("Steps, jitter and floor (world frame, body joints): max and 99th percentile of the "
                     "one-frame root (hips) and joint steps over all frames, mean joint acceleration "
                     "|p[n+1] - 2p[n] + p[n-1]|, and the deepest foot joint under the actor's floor "
                     "(per foot joint, the 2nd percentile of the actor's heights in the window). These "
                     "windows are sampled one at a time, so they show jitter, not window seams: seams "
                     "are measured on whole clips by `python -m model_core quality`.")
        notes.append(f"Foot sliding: mean horizontal foot-joint speed on contact steps, contact = within "
                     f"{cfg.foot_height * 100:.0f} cm of that joint's lowest point in the window and slower "
                     f"than {cfg.foot_speed * 1000:.0f} mm/frame, in the world frame.")
    else:
        notes.append("Foot sliding: not computed, the dataset gives no per-window origin/yaw, so world "
                     "foot trajectories cannot be recovered from actor-root-relative windows.")
    if contact_frames:
        notes.append(f"Hand-contact distance: mean nearest reactor-actor hand-joint distance (wrists and "
                     f"hand joints) on the {contact_frames} GT frames where it is below "
                     f"{cfg.contact_threshold * 100:.0f} cm.")
    else:
        notes.append(f"Hand-contact distance: the GT never comes within {cfg.contact_threshold * 100:.0f} cm "
                     "hand to hand in these windows, so it is not defined here.")


# ---- CLI --------------------------------------------------------------------------------
def _log(msg: str) -> None:
    print(f"evaluate: {msg}", file=sys.stderr, flush=True)


SPLIT_FIELDS = ("format", "root", "skeleton", "fps", "holdout", "holdout_fraction", "holdout_start",
                "drop_first_frame", "seed")


def split_mismatch(trained: DataConfig, evaluated: DataConfig) -> list[str]:
    """Data fields that define the train/val split and differ (so val could hold training frames)."""
    fields = list(SPLIT_FIELDS) + (["window", "stride"] if evaluated.holdout == "windows" else [])
    diff = []
    for f in fields:
        a, b = getattr(trained, f), getattr(evaluated, f)
        if f == "root":
            a, b = os.path.realpath(a), os.path.realpath(b)
        if a != b:
            diff.append(f"{f}: trained {getattr(trained, f)!r}, evaluating {getattr(evaluated, f)!r}")
    return diff


def feature_encoders(train, train_arrays: dict, skeleton: Skeleton, data: DataConfig, cfg: EvalConfig,
                     folder: Path) -> dict[str, FeatureEncoder]:
    """Load or train (and save) the body/hands feature encoders for this data split."""
    fcfg = FeatureConfig()
    key = json.dumps({"data": {f: getattr(data, f) for f in SPLIT_FIELDS + ("window", "stride")},
                      "features": dataclasses.asdict(fcfg), "version": FEATURES_VERSION,
                      "steps": cfg.feature_steps,
                      "seed": cfg.seed}, sort_keys=True)
    tag = hashlib.sha1(key.encode()).hexdigest()[:10]
    out = {}
    for part in ("body", "hands"):
        joints = skeleton.num_body if part == "body" else skeleton.num_hand
        if joints == 0:
            continue
        path = folder / f"features_{skeleton.name}_{part}_{tag}.pt"
        if path.exists():
            enc = FeatureEncoder.load(path)
            enc.check_fits(part, joints, skeleton.name)
            _log(f"feature encoder ({part}) loaded from {path}")
        else:
            _log(f"training the {part} feature encoder on {len(train)} training windows ({cfg.feature_steps} steps)")
            enc = train_feature_encoder(train, part, cfg.feature_steps, cfg.seed, fcfg, skeleton.name, _log,
                                        arrays=train_arrays)
            enc.save(path)
            _log(f"feature encoder ({part}) saved to {path}")
        out[part] = enc
    return out


def guidance_note(val: dict[str, np.ndarray], skeleton: Skeleton, threshold: float) -> str:
    """How often spatial guidance would act on the GT validation frames (it needs an interacting wrist)."""
    from ..model import interaction_masks

    a, r = interaction_masks(torch.from_numpy(val["actor_body"]), torch.from_numpy(val["reactor_body"]),
                             skeleton, threshold)
    active = float((r * a.amax(dim=-1, keepdim=True)).amax(dim=-1).mean())
    return (f"Spatial guidance only acts on frames where a reactor wrist is within {threshold:.2f} m of "
            f"the actor's body and an actor wrist within {threshold:.2f} m of the reactor's: on the GT "
            f"validation windows that holds on {100 * active:.0f}% of frames, which bounds how much the "
            "'w/o spatial guidance' row can differ.")


def _check_same_windows(val, arrays: dict[str, np.ndarray]) -> None:
    """The re-normalized validation windows must be exactly what the dataset yields."""
    item = val[0]
    for key in ("actor_body", "reactor_body", "reactor_hands"):
        got = np.asarray(item[key])
        if got.shape != arrays[key][0].shape or not np.allclose(got, arrays[key][0], atol=1e-4):
            raise ValueError(f"validation windows from world_window() do not match the dataset's "
                             f"{key!r}: is the validation split augmented?")


def _parse(argv: list[str] | None) -> argparse.Namespace:
    d = EvalConfig()
    p = argparse.ArgumentParser(prog="python -m model_core evaluate", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="the ReMoS checkpoint to evaluate")
    p.add_argument("--checkpoint-ablation", action="append", default=[], metavar="NAME=PATH",
                   help="an extra checkpoint row, e.g. 'w/o diffusion=runs/reg/final.pt' (also no_diffusion, "
                        "no_cost, no_reaction)")
    p.add_argument("--data", help="config name or TOML whose [data] section picks the data "
                                  "(default: the checkpoint's own data config)")
    p.add_argument("--samples", type=int, default=d.samples, help="K samples per window")
    p.add_argument("--ddim-steps", type=int, default=d.ddim_steps)
    p.add_argument("--quality", choices=("fast", "balanced", "best"), default=GenerationSettings.quality,
                   help="the product row's quality, as the panel's (default: %(default)s)")
    p.add_argument("--no-clean-up", action="store_true",
                   help="generate without the pipeline's cleanup (the raw sampler's windows)")
    p.add_argument("--ablation-sampler", choices=("ddpm", "ddim"), default=d.ablation_method)
    p.add_argument("--skip-ddpm", action="store_true", help="leave out the DDPM row (slow on CPU)")
    p.add_argument("--max-windows", type=int, default=d.max_windows, help="0 = all validation windows")
    p.add_argument("--contact-threshold", type=float, default=d.contact_threshold, help="metres")
    p.add_argument("--feature-steps", type=int, default=d.feature_steps)
    p.add_argument("--features", default="runs/eval", help="folder for the feature-encoder checkpoints")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default=d.device)
    p.add_argument("--reaction-strengths", type=_floats, default=d.reaction_strengths, metavar="W[,W...]",
                   help="also a ReMoS DDIM row at each of these classifier-free guidance scales on the "
                        "actor (checkpoints with a 'no actor' memory; 1 = the plain conditional row)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--allow-split-mismatch", action="store_true",
                   help="evaluate even if --data splits differently from the checkpoint's training data")
    p.add_argument("--out", help="write the markdown section to this file")
    p.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    return p.parse_args(argv)


def _floats(text: str) -> tuple[float, ...]:
    """'0.5,1' -> (0.5, 1.0) for argparse."""
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, not {text!r}") from None


def _ablation(spec: str) -> tuple[str, str]:
    if "=" not in spec:
        raise ConfigError(f"--checkpoint-ablation {spec!r}: write NAME=PATH, e.g. 'no_cost=runs/nocost/final.pt'")
    name, path = spec.split("=", 1)
    name = ABLATION_NAMES.get(name.strip(), name.strip())
    return name, path.strip()


def main(argv: list[str] | None = None) -> int:
    """CLI entry: build predictors, evaluate on the validation split, print/write the table."""
    threads = torch.get_num_threads()
    try:
        return _main(argv)
    finally:
        torch.set_num_threads(threads)  # --threads must not leak into a calling process


def _main(argv: list[str] | None) -> int:
    from ..checkpoint import CheckpointError, load_checkpoint
    from ..motion.dataset import build_datasets

    args = _parse(argv)
    try:
        cfg = build_section(EvalConfig, {
            "samples": args.samples, "ddim_steps": args.ddim_steps, "ablation_method": args.ablation_sampler,
            "skip_ddpm": args.skip_ddpm, "max_windows": args.max_windows, "seed": args.seed,
            "contact_threshold": args.contact_threshold, "feature_steps": args.feature_steps,
            "device": args.device, "reaction_strengths": args.reaction_strengths}, "evaluate")
        ablations = [_ablation(s) for s in args.checkpoint_ablation]
        if args.threads:
            torch.set_num_threads(args.threads)
        model = load_checkpoint(args.checkpoint)
        data = load_config(args.data).data if args.data else model.config.data
        diff = split_mismatch(model.config.data, data)
        if diff and not args.allow_split_mismatch:
            raise ConfigError("the evaluation data splits differently from the data the checkpoint was "
                              "trained on, so validation windows could contain training frames: "
                              + "; ".join(diff) + ". Use the training config or --allow-split-mismatch.")
        if abs(data.fps - model.fps) > 1e-6:
            raise ConfigError(f"data fps {data.fps} differs from the checkpoint's {model.fps}")
        skeleton = model.skeleton
        _log(f"data {data.format} at {data.root} (skeleton {skeleton.name}, {data.fps:g} fps, window {data.window})")
        train, val = build_datasets(data, skeleton)
        with torch.random.fork_rng():  # the augmentation draws from torch's RNG: make them repeatable
            torch.manual_seed(cfg.seed)
            train_arrays = dataset_arrays(train, FeatureConfig().pool_passes)
        bank = plain_windows(train, skeleton)  # nearest neighbour and mean pose: as recorded
        val_arrays = plain_windows(val, skeleton)
        _check_same_windows(val, val_arrays)
        idx = evenly_spaced(len(val), cfg.max_windows)
        val_arrays = {k: v[idx] for k, v in val_arrays.items()}
        _log(f"{len(train)} training windows, {len(val)} validation windows, evaluating {len(idx)}")
        encoders = feature_encoders(train, train_arrays, skeleton, data, cfg, Path(args.features))

        base = model.config.sampler
        ddim = replace(base, method="ddim", steps=cfg.ddim_steps)
        abl = ddim if cfg.ablation_method == "ddim" else replace(base, method="ddpm")
        clean = not args.no_clean_up

        def row(m, sampler):   # every generation row runs the product's pipeline
            return PipelinePredictor(m, sampler_pipelines(m, sampler, cfg.device, clean))

        predictors: list[tuple[str, Predictor]] = []
        settings = GenerationSettings(quality=args.quality, clean_up=clean, device=cfg.device)
        p = PipelinePredictor(model, product_pipelines(model, settings))
        predictors.append((f"ReMoS, the product's settings (quality {args.quality}: {p.label})", p))
        if not cfg.skip_ddpm:
            p = row(model, replace(base, method="ddpm"))
            predictors.append((f"ReMoS {p.label}", p))
        p = row(model, ddim)
        predictors.append((f"ReMoS {p.label}", p))
        if cfg.reaction_strengths and not getattr(model, "null_actor", None):
            raise ConfigError(f"{args.checkpoint} has no 'no actor' memory: --reaction-strengths needs one")
        for w in cfg.reaction_strengths:
            p = row(model, ddim.at_strength(w))
            predictors.append((f"ReMoS {p.label}, reaction strength {w:g}", p))
        predictors.append(("nearest neighbour", NearestNeighbour(arrays=bank)))
        others = []
        for name, path in ablations:
            other = load_checkpoint(path)
            if other.skeleton.joint_names != skeleton.joint_names or other.fps != model.fps:
                raise ConfigError(f"ablation {name!r} ({path}) uses another skeleton or fps than {args.checkpoint}")
            diff = split_mismatch(other.config.data, data)
            if diff and not args.allow_split_mismatch:
                raise ConfigError(f"ablation {name!r} ({path}) was trained on another split: " + "; ".join(diff))
            p = row(other, replace(other.config.sampler, method=abl.method, steps=abl.steps))
            label = name if not p.stochastic else f"{name} ({p.label})"
            (predictors if name == "w/o diffusion" else others).append((label, p))
        predictors.append(("static mean pose", StaticMeanPose(arrays=bank)))
        predictors += others
        p = row(model, replace(abl, guidance=0.0))
        predictors.append((f"w/o spatial guidance ({p.label})", p))
    except (ConfigError, CheckpointError, ValueError, FileNotFoundError) as exc:
        _log(f"error: {exc}")
        return 2

    started = time.perf_counter()
    report = evaluate(predictors, val_arrays, skeleton, cfg, encoders, _log)
    report.notes.append(guidance_note(val_arrays, skeleton, base.contact_threshold))
    device = predictors[-1][1].sampler.device
    report.meta = {
        "checkpoint": args.checkpoint, "ablations": {n: p for n, p in ablations} or "none",
        "data": f"{data.format} {data.root} (holdout {data.holdout}, fraction {data.holdout_fraction})",
        "skeleton / fps / window": f"{skeleton.name} / {model.fps:g} / {model.window}",
        "samples K": cfg.samples, "guidance (checkpoint sampler)": base.guidance,
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPUs, torch "
                   f"{torch.__version__}, device {device}"
                   + (f" ({torch.cuda.get_device_name()})" if str(device).startswith("cuda") else ""),
        "evaluation time": f"{time.perf_counter() - started:.0f} s",
    }
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.markdown())
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(report.markdown())
        os.replace(tmp, out)
        _log(f"wrote {out}")
    return 0
