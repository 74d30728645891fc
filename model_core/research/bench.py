"""Sampling benchmark: python -m model_core bench [--configs cpu,paper] [--json] [--full].

For random-weight models (speed does not depend on the weights) it prints, per config and
sampler: seconds per window (body + hands; the minimum of --repeats runs), milliseconds per
denoising step of each stage, the network calls each stage made (counted as they run: a stage
under classifier-free guidance, reaction strength other than 1, calls its network twice per
step), the model's FLOPs per step (counted with
torch.utils.flop_counter), the achieved GFLOP/s and its fraction of this machine's fp32
matmul peak (a large torch.mm timed in the same run), the seconds the window's FLOPs take at
that peak (bf16 rows: the faster of the fp32 and bf16 peaks; no implementation of the row
runs faster here), and peak memory. The paper config's
DDPM-500 on a CPU takes minutes, so by default it is timed over its first steps and
extrapolated (marked so); `--full` runs it to the end. Then sampler parity on the starter:
each fast sampler's body MPJPE, one-frame step, jitter and seam jitter on the CMU validation
windows relative to DDPM-500 (skipped, with the reason, without ../shared/data).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from ..config import ConfigError, SamplerConfig, load_config
from ..model import ReMoS
from ..devices import resolve_device
from ..sampler import ReactionSampler
from ..skeleton import preset
from ..threads import set_threads

SKELETON_FOR = {"paper": "remocap", "cpu": "cmu"}
LONG_RUN_S = 20.0
SPEED_SAMPLERS = ("ddpm-500", "ddim-50", "ddim-20", "ddim-10", "dpmpp2m-20", "dpmpp2m-10", "dpmpp2m-8",
                  "dpmpp2m-10:bfloat16", "dpmpp2m-8:bfloat16", "dpmpp2m-5:bfloat16")


def _reset_peak() -> None:
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _peak_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated() / 2 ** 20
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def rest_pose(skeleton) -> np.ndarray:
    """A plausible upright rest pose (only the sampler's speed is measured)."""
    rng = np.random.default_rng(0)
    pos = np.zeros((skeleton.num_joints, 3))
    for j, p in enumerate(skeleton.parents):
        pos[j] = (pos[p] if p >= 0 else np.array([0.0, 1.0, 0.0])) + rng.normal(scale=0.08, size=3)
    for name, x in ((skeleton.left_hip, 0.1), (skeleton.right_hip, -0.1),
                    (skeleton.left_shoulder, 0.2), (skeleton.right_shoulder, -0.2)):
        pos[skeleton.index(name), 0] = x
    return pos


def _bench_actor(model: ReMoS, frames: int) -> np.ndarray:
    actor = np.repeat(rest_pose(model.skeleton)[None], frames, axis=0)
    return actor + np.random.default_rng(1).normal(scale=0.01, size=actor.shape)


def best_seconds(fn, device: torch.device, repeats: int) -> float:
    """The fastest of `repeats` timed calls of fn() after one warm-up call (device synchronized)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return best


def matmul_peak_gflops(device: str | torch.device = "cpu", size: int = 2048, repeats: int = 5,
                       dtype: torch.dtype = torch.float32, budget_s: float = 0.5) -> float:
    """This machine's matmul throughput now: the best of `repeats` square products, as the
    Linear layers run them (`F.linear`), at `size` or less where one product would take more
    than `budget_s` (bf16 on a CPU without bf16 units runs 10-100x slower than fp32: a 2048
    product there takes seconds, `torch.mm` minutes)."""
    import torch.nn.functional as F

    dev = torch.device(device)

    def rate(n: int, runs: int) -> float:
        a = torch.randn(n, n, device=dev).to(dtype)
        b = torch.randn(n, n, device=dev).to(dtype)
        return 2 * n ** 3 / best_seconds(lambda: F.linear(a, b), dev, runs) / 1e9

    probe = 512
    affordable = int((rate(probe, 2) * 1e9 * budget_s / 2) ** (1 / 3))
    return rate(max(probe, min(size, affordable)), repeats)


def _flash_cpu_flops(query, key, value, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query, key, value)


# the counter knows the CUDA attention kernels but not the CPU flash kernel
_FLOP_EXTRA = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _flash_cpu_flops}


@torch.no_grad()
def step_flops(model: ReMoS, frames: int, device: str | torch.device = "cpu") -> dict[str, int]:
    """FLOPs of one denoising network call per stage on a `frames` window (actor encoding,
    computed once per window, not included)."""
    dev = torch.device(device)
    skel, out = model.skeleton, {}
    for stage, joints in (("body", skel.num_body), ("hand", skel.num_hand)):
        if stage == "hand" and model.hand is None:
            out[stage] = 0
            continue
        net = model.stage_network(stage)
        actor = torch.randn(1, frames, joints, 3, device=dev)
        memory = net.encode_actor(actor)
        context = torch.randn(1, frames, skel.num_body * 3, device=dev) if stage == "hand" else None
        mask = torch.ones(1, frames, joints, device=dev) if stage == "hand" else None
        x_t, t = torch.randn(1, frames, joints, 3, device=dev), torch.tensor([100], device=dev)
        net.denoise(x_t, t, memory, context, mask, mask)    # as in sampling: t's embedding is kept
        with FlopCounterMode(display=False, custom_mapping=_FLOP_EXTRA) as counter:
            net.denoise(x_t, t, memory, context, mask, mask)
        out[stage] = int(counter.get_total_flops())
    return out


def row_peak(cfg: SamplerConfig, peak: float, peak_bf16: float) -> float:
    """GFLOP/s a row can reach at most: the fp32 peak, or for bf16 rows the faster of both (a CPU
    without bf16 units runs bf16 kernels in fp32 arithmetic, some faster than its bf16 matmul)."""
    return max(peak, peak_bf16) if cfg.precision == "bfloat16" else peak


@contextmanager
def counting_network_calls(model) -> Iterator[dict[str, dict[str, int]]]:
    """While inside, count each stage network's denoising calls and the windows they carry:
    {"body": {"calls": n, "windows": w}, "hand": {...}} (every real call, guided passes included)."""
    counts: dict[str, dict[str, int]] = {}
    wrapped = []
    for stage in ("body", "hand"):
        net = getattr(model, stage, None)
        if net is None or not hasattr(net, "denoise"):
            continue
        tally = counts[stage] = {"calls": 0, "windows": 0}

        def counted(x_t, *args, _denoise=net.denoise, _tally=tally, **kwargs):
            _tally["calls"] += 1
            _tally["windows"] += int(x_t.shape[0])
            return _denoise(x_t, *args, **kwargs)

        net.denoise = counted   # an instance attribute: every caller's `net.denoise` goes through it
        wrapped.append(net)
    try:
        yield counts
    finally:
        for net in wrapped:
            del net.denoise


def window_flops(flops: dict[str, int], calls: dict[str, dict[str, int]]) -> float:
    """FLOPs of the denoising network calls counted over one window: the per-call FLOPs of each
    stage (`step_flops`) times the windows its counted calls carried."""
    return float(sum(flops.get(stage, 0) * c["windows"] for stage, c in calls.items()))


def attention_calls(model: ReMoS, frames: int) -> list[tuple[int, int]]:
    """(batch, sequence length) of each attention call of one body denoising step: one call
    over all N*J tokens for full attention, N frames of J joints then J joints of N frames
    for factorized (spatial-temporal) attention; self-attention, then cross-attention."""
    cfg, n, j = model.config.model, frames, model.skeleton.num_body
    calls = {"full": [(1, n * j)], "cost": [(1, n * j)], "spatial_temporal": [(n, j), (j, n)]}
    return (calls[cfg.self_attention] + calls[cfg.cross_attention]) * cfg.decoder_layers


@torch.no_grad()
def attention_floor(model: ReMoS, frames: int, device: str | torch.device = "cpu", repeats: int = 5,
                    window_steps: int = 50) -> dict:
    """The body stage's attention kernels alone at this window: ms per denoising step (fp32
    and bf16, each call shape the best of `repeats`), and the seconds they take in a window of
    `window_steps` steps: a floor no sampler of that many steps can go under."""
    import torch.nn.functional as F

    dev = torch.device(device)
    cfg = model.config.model
    head = cfg.d_model // cfg.heads
    calls = attention_calls(model, frames)
    out = {"tokens": frames * model.skeleton.num_body, "heads": cfg.heads, "head_dim": head,
           "calls_per_step": len(calls), "factorized": any(b > 1 for b, _ in calls),
           "window_steps": window_steps}
    flops = sum(4 * cfg.heads * b * length * length * head for b, length in calls)
    for dtype, tag in ((torch.float32, "fp32"), (torch.bfloat16, "bf16")):
        per_shape = {}
        for shape in dict.fromkeys(calls):
            q, k, v = (torch.randn(shape[0], cfg.heads, shape[1], head, device=dev, dtype=dtype) for _ in range(3))
            per_shape[shape] = best_seconds(lambda: F.scaled_dot_product_attention(q, k, v), dev, repeats)
        step = sum(per_shape[shape] for shape in calls)
        out[f"{tag}_step_ms"] = step * 1000
        out[f"{tag}_gflops"] = flops / step / 1e9
        out[f"{tag}_window_s"] = step * window_steps
    return out


def time_sampling(model: ReMoS, method: str, steps: int, frames: int, device: str,
                  max_steps: int | None = None, precision: str = "float32", repeats: int = 1,
                  cache: bool = True) -> dict:
    """Seconds to sample one window of `frames` (body + hands), the best of `repeats` runs,
    and the median milliseconds per denoising step of each stage in that run.

    With max_steps below the run's step count, a DDIM run of max_steps steps is timed and
    scaled (each step costs one network call per stage whatever the scheduler).
    """
    cfg = dataclasses.replace(model.config.sampler, method=method, steps=steps, precision=precision,
                              cache=cache)
    per_stage = ReactionSampler(model, cfg, device).steps_per_stage()
    scale = 1.0
    if max_steps and max_steps < per_stage:
        cfg, scale = dataclasses.replace(cfg, method="ddim", steps=max_steps), per_stage / max_steps
    sampler = ReactionSampler(model, cfg, device)
    actor = _bench_actor(model, frames)
    warm = ReactionSampler(model, dataclasses.replace(cfg, method="ddim", steps=2), device)
    warm.run(actor, seed=0).run_to_end()
    _reset_peak()
    best, best_steps, best_calls = float("inf"), {}, {}
    for i in range(max(1, repeats)):
        if i and best > LONG_RUN_S:   # repeats are for short runs, where load spikes matter most
            break
        per_step: dict[str, list[float]] = {"body": [], "hand": []}
        with counting_network_calls(model) as calls:
            start = last = time.perf_counter()
            for progress in sampler.run(actor, seed=0):
                _sync(sampler.device)
                now = time.perf_counter()
                per_step[progress.stage].append(now - last)
                last = now
            seconds = (time.perf_counter() - start) * scale
        if seconds < best:
            best, best_steps, best_calls = seconds, per_step, calls
    ms = {f"{stage}_ms_per_step": float(np.median(v) * 1000) if v else 0.0 for stage, v in best_steps.items()}
    # an extrapolated row's calls are scaled as its seconds are (each step calls alike)
    counted = {stage: {k: int(round(v * scale)) for k, v in c.items()} for stage, c in best_calls.items()}
    steps = {f"{stage}_steps": int(round(len(v) * scale)) for stage, v in best_steps.items()}
    return {"seconds": best, "peak_mib": _peak_mib(sampler.device), "extrapolated": scale != 1.0, **ms, **steps,
            "network_calls": counted, **{f"{stage}_calls": c["calls"] for stage, c in counted.items()}}


# ---- sampler parity on the starter ------------------------------------------------------------
from ..settings import STARTER  # noqa: E402  (the bundled starter checkpoint)
ODE_STEPS = 100
PARITY_SAMPLERS = ("ddpm-500", "ddim-50", "ddim-20", "ddim-10", "ddim-5", "dpmpp2m-20", "dpmpp2m-10",
                   "dpmpp2m-8", "dpmpp2m-5", "dpmpp2m-3", "dpmpp2m-10:bfloat16", "dpmpp2m-8:bfloat16",
                   "dpmpp2m-5:bfloat16")


def parse_sampler(spec: str, base: SamplerConfig) -> SamplerConfig:
    """'ddim-50', 'ddpm-500', 'dpmpp2m-10:bfloat16' -> the base config with those settings."""
    name, _, precision = spec.strip().lower().partition(":")
    method, _, steps = name.partition("-")
    try:
        return dataclasses.replace(base, method=method, steps=int(steps or base.steps),
                                   precision=precision or "float32")
    except (ValueError, ConfigError) as exc:
        raise ConfigError(f"sampler {spec!r}: write METHOD-STEPS[:PRECISION], e.g. ddim-50 or "
                          f"dpmpp2m-10:bfloat16 ({exc})") from None


def sampler_label(cfg: SamplerConfig) -> str:
    """'DDIM-50', 'DPMPP2M-10 bf16'."""
    steps = 500 if cfg.method == "ddpm" else cfg.steps
    return f"{cfg.method.upper()}-{steps}" + (" bf16" if cfg.precision == "bfloat16" else "")


def frame_steps_mm(x: np.ndarray) -> float:
    """Mean one-frame joint displacement (mm) of (..., N, J, 3) positions."""
    return float(np.linalg.norm(np.diff(x, axis=-3), axis=-1).mean() * 1000)


def acceleration_mm(x: np.ndarray, frames: slice | None = None) -> float:
    """Mean second difference ||x[n+1] - 2 x[n] + x[n-1]|| (mm/frame^2), optionally at some frames."""
    acc = np.linalg.norm(x[..., 2:, :, :] - 2 * x[..., 1:-1, :, :] + x[..., :-2, :, :], axis=-1)
    return float((acc if frames is None else acc[..., frames, :]).mean() * 1000)


def sampler_parity(specs: list[str], checkpoint: Path = STARTER, samples: int = 4, seed: int = 0,
                   device: str = "cpu", log=lambda s: None) -> dict:
    """Body MPJPE, distance from the converged ODE solution, one-frame step, jitter and seam
    jitter of each sampler relative to DDPM-500 on the checkpoint's validation windows;
    {'skipped': reason} without the data."""
    from .baselines import SamplerPredictor
    from ..checkpoint import load_checkpoint
    from .evaluate import plain_windows
    from ..motion.dataset import build_datasets
    from ..motion.resample import sample_at

    model = load_checkpoint(checkpoint)
    data = model.config.data
    try:
        _, val = build_datasets(data, model.skeleton)
    except (OSError, ValueError) as exc:
        return {"skipped": f"no validation data for {checkpoint.name} ({data.root}): {exc}"}
    arrays = plain_windows(val, model.skeleton)
    body_idx = model.skeleton.body_indices
    # the whole held-out segment of each role, longer than a window: sampled in overlapping
    # windows, so the seam (where the second window takes over) is measured too
    clips = []
    for seg in val.segments:
        times = np.arange(0, seg.a.shape[0] - 1, seg.fps / data.fps)
        clips += [sample_at(seg.a, times), sample_at(seg.b, times)]
    clips = [c for c in clips if c.shape[0] > model.window]
    def sample_windows(cfg: SamplerConfig) -> tuple[np.ndarray, SamplerPredictor]:
        pred = SamplerPredictor(None, cfg, device, model=model)
        body, _ = zip(*(pred.predict(arrays["actor_body"][w], arrays["actor_hands"][w], samples, seed + 100 * w)
                        for w in range(arrays["actor_body"].shape[0])))
        return np.stack(body), pred                                       # (W, K, N, J_B, 3)

    # the deterministic samplers all integrate one ODE from the same noise: its converged
    # solution tells how far a few-step solver is from where more steps would take it
    ode, _ = sample_windows(dataclasses.replace(model.config.sampler, method="dpmpp2m", steps=ODE_STEPS))
    rows = []
    for spec in specs:
        cfg = parse_sampler(spec, model.config.sampler)
        started = time.perf_counter()
        body, pred = sample_windows(cfg)
        deterministic = cfg.method != "ddpm" and not (cfg.method == "ddim" and cfg.eta > 0)
        row = {"sampler": sampler_label(cfg),
               "mpjpe_body_mm": float(np.linalg.norm(body - arrays["reactor_body"][:, None], axis=-1).mean() * 1000),
               "ode_error_mm": float(np.linalg.norm(body - ode, axis=-1).mean() * 1000) if deterministic else None,
               "step_mm": frame_steps_mm(body), "accel_mm": acceleration_mm(body)}
        seams = []
        for c, clip in enumerate(clips):
            out = pred.sampler.run(clip, variations=samples, seed=seed + 7 * c).run_to_end()[:, :, body_idx]
            seam = model.window - 1                    # second differences centred on the seam frames
            seams.append(acceleration_mm(out, slice(seam - 2, seam + 1)) / acceleration_mm(out))
        row["seam_accel_ratio"] = float(np.mean(seams)) if seams else float("nan")
        row["seconds"] = time.perf_counter() - started
        rows.append(row)
        ode_text = "-" if row["ode_error_mm"] is None else f"{row['ode_error_mm']:.1f}"
        log(f"  parity {row['sampler']:18s} MPJPE {row['mpjpe_body_mm']:6.1f} mm  from ODE {ode_text} mm  accel "
            f"{row['accel_mm']:5.2f}  seam/mean accel {row['seam_accel_ratio']:.2f}  ({row['seconds']:.0f} s)")
    ref = next((r for r in rows if r["sampler"] == "DDPM-500"), None)
    for r in rows:
        for key in ("mpjpe_body_mm", "step_mm", "accel_mm", "seam_accel_ratio"):
            r[f"{key}_vs_ddpm"] = r[key] / ref[key] if ref else None
    truth = np.stack([arrays["reactor_body"]])
    return {"checkpoint": checkpoint.name, "windows": int(arrays["actor_body"].shape[0]), "samples": samples,
            "seam_clips": len(clips), "real_partner": {"step_mm": frame_steps_mm(truth), "accel_mm": acceleration_mm(truth)},
            "rows": rows}


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def run_bench(configs: list[str], frames: int, device: str, full: bool,
              samplers: list[str] = list(SPEED_SAMPLERS), repeats: int = 3,
              parity: list[str] | None = list(PARITY_SAMPLERS), parity_samples: int = 4) -> dict:
    """All measurements as a dict (the table and --json print this)."""
    torch.manual_seed(0)
    dev = resolve_device(device)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    peak = matmul_peak_gflops(dev)
    peak_bf16 = matmul_peak_gflops(dev, dtype=torch.bfloat16)
    result = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "device": str(dev), "threads": torch.get_num_threads(),
                          "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "gpu": torch.cuda.get_device_name() if dev.type == "cuda" else None,
                          "matmul_peak_gflops": peak,
                          "matmul_peak_bf16_gflops": peak_bf16,
                          "load_average_start": _load()},
              "frames": frames, "repeats": repeats, "rows": []}
    for name in configs:
        if name == "starter":   # the shipped weights and sampler settings, at their own window
            from ..checkpoint import load_checkpoint
            model = load_checkpoint(STARTER, dev)
            config, skel, window = model.config, model.skeleton, model.window
        else:
            config = load_config(name)
            skel = preset(SKELETON_FOR.get(name, config.data.skeleton))
            model, window = ReMoS.from_config(config, skel, window=frames), frames
        counts = model.parameter_counts()
        flops = step_flops(model, window, dev)
        result.setdefault("attention", {})[name] = attention_floor(model, window, dev)
        for spec in samplers:
            cfg = parse_sampler(spec, config.sampler)
            slow = name not in ("cpu", "starter") and cfg.method == "ddpm" and dev.type == "cpu" and not full
            m = time_sampling(model, cfg.method, cfg.steps, window, device, max_steps=40 if slow else None,
                              precision=cfg.precision, repeats=1 if slow else repeats)
            calls = m.pop("network_calls")
            # a step's FLOPs: every counted call of each stage, spread over that stage's steps
            per_step = sum(flops[stage] * c["windows"] / max(m.get(f"{stage}_steps", 0), 1)
                           for stage, c in calls.items()) / 1e9
            step_s = (m["body_ms_per_step"] + m["hand_ms_per_step"]) / 1000
            gflops = per_step / step_s if step_s > 0 else 0.0
            window_gflop = window_flops(flops, calls) / 1e9
            result["rows"].append({"config": name, "frames": window, "skeleton": skel.name, "body_params": counts["body"],
                                   "hand_params": counts["hand"], "sampler": sampler_label(cfg), **m,
                                   "precision": cfg.precision, "gflop_per_step": per_step,
                                   "gflops": gflops, "peak_fraction": gflops / peak,
                                   "window_gflop": window_gflop,
                                   "at_peak_s": window_gflop / row_peak(cfg, peak, peak_bf16)})
            log(f"  {name:6s} {sampler_label(cfg):18s} {m['seconds']:8.2f} s  body {m['body_ms_per_step']:6.1f} "
                f"hand {m['hand_ms_per_step']:6.1f} ms/step  {gflops:6.1f} GFLOP/s ({gflops / peak:.0%} of peak)")
    result["machine"]["load_average_end"] = _load()
    if parity:
        result["parity"] = sampler_parity(parity, samples=parity_samples, device=device, log=log)
    return result


def format_table(result: dict) -> str:
    """Markdown tables of a run_bench result."""
    mach = result["machine"]
    lines = [f"Sampling one {result['frames']}-frame window (body + hands), random weights, best of "
             f"{result['repeats']}; device {mach['device']} ({mach['gpu'] or mach['cpu']}, {mach['threads']} "
             f"threads), torch {mach['torch']}; fp32 matmul peak {mach['matmul_peak_gflops']:.0f} GFLOP/s "
             f"(bf16 {mach['matmul_peak_bf16_gflops']:.0f}); load average {mach['load_average_start']} -> "
             f"{mach['load_average_end']}.", "",
             "| config | skeleton | body params | hand params | sampler | s / window | body ms/step | "
             "hand ms/step | network calls (body + hand) | GFLOP/step | GFLOP/s | of fp32 peak | s at peak | "
             "peak MiB |",
             "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        mark = " (extrapolated)" if r["extrapolated"] else ""
        lines.append(f"| {r['config']} | {r['skeleton']} | {r['body_params'] / 1e6:.2f}M | "
                     f"{r['hand_params'] / 1e6:.2f}M | {r['sampler']} | {r['seconds']:.2f}{mark} | "
                     f"{r['body_ms_per_step']:.1f} | {r['hand_ms_per_step']:.1f} | "
                     f"{r.get('body_calls', 0)} + {r.get('hand_calls', 0)} | {r['gflop_per_step']:.2f} | "
                     f"{r['gflops']:.0f} | {r['peak_fraction']:.0%} | {r['at_peak_s']:.2f} | {r['peak_mib']:.0f} |")
    speedups = []
    for cfg in dict.fromkeys(r["config"] for r in result["rows"]):
        rows = {r["sampler"]: r["seconds"] for r in result["rows"] if r["config"] == cfg}
        if "DDPM-500" in rows and "DDIM-50" in rows:
            speedups.append(f"{cfg}: DDIM-50 is {rows['DDPM-500'] / rows['DDIM-50']:.1f}x faster than DDPM-500")
    lines += ["", "'s at peak': the window's counted FLOPs at this machine's measured matmul peak (bf16 rows: "
              "the faster of the fp32 and bf16 peaks), the least time any implementation of that model and "
              "sampler can take here."]
    lines += speedups
    for cfg, a in result.get("attention", {}).items():
        layout = "factorized, per frame and per joint" if a.get("factorized") else "full"
        lines.append(f"{cfg}: the body stage's attention kernels alone ({a['tokens']} tokens, {layout}, "
                     f"{a['heads']} heads of {a['head_dim']}, {a['calls_per_step']} calls per step) take "
                     f"{a['fp32_step_ms']:.2f} ms per step in fp32 ({a['fp32_gflops']:.0f} GFLOP/s) and "
                     f"{a['bf16_step_ms']:.2f} ms in bf16 ({a['bf16_gflops']:.0f} GFLOP/s): "
                     f"{a['fp32_window_s']:.2f} s / {a['bf16_window_s']:.2f} s of any {a['window_steps']}-step window")
    par = result.get("parity")
    if par:
        lines.append("")
        if "skipped" in par:
            lines.append(f"Sampler parity skipped: {par['skipped']}")
        else:
            real = par["real_partner"]
            lines += [f"Sampler parity on {par['checkpoint']}: {par['windows']} CMU validation windows x "
                      f"{par['samples']} samples, seam over {par['seam_clips']} held-out clips longer than a "
                      f"window; the real partner steps {real['step_mm']:.1f} mm/frame, accel "
                      f"{real['accel_mm']:.2f} mm/frame^2.", "",
                      f"'from ODE' is the mean body-joint distance to the converged deterministic "
                      f"solution (DPM-Solver++ with {ODE_STEPS} steps, same noise).", "",
                      "| sampler | MPJPE body mm | vs DDPM-500 | from ODE mm | step mm/frame | accel mm/frame^2 | "
                      "vs DDPM-500 | seam/mean accel | vs DDPM-500 |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
            fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
            for r in par["rows"]:
                lines.append(f"| {r['sampler']} | {r['mpjpe_body_mm']:.1f} | {fmt(r['mpjpe_body_mm_vs_ddpm'])} | "
                             f"{fmt(r['ode_error_mm'])} | {r['step_mm']:.1f} | {r['accel_mm']:.2f} | {fmt(r['accel_mm_vs_ddpm'])} | "
                             f"{r['seam_accel_ratio']:.2f} | {fmt(r['seam_accel_ratio_vs_ddpm'])} |")
    return "\n".join(lines)


def _specs(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def main(argv: list[str]) -> int:
    """CLI entry."""
    p = argparse.ArgumentParser(prog="python -m model_core bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default="cpu,paper",
                   help="comma-separated config names; 'starter': the shipped checkpoint with its own sampler "
                        "settings (reaction strength included) at its own window")
    p.add_argument("--frames", type=int, default=50)
    p.add_argument("--device", default="auto")
    p.add_argument("--full", action="store_true", help="run the paper DDPM-500 to the end on CPU")
    p.add_argument("--samplers", default=",".join(SPEED_SAMPLERS),
                   help="METHOD-STEPS[:bfloat16], comma-separated (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per row; the fastest counts")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: physical cores but one)")
    p.add_argument("--parity", default=",".join(PARITY_SAMPLERS),
                   help="samplers compared with DDPM-500 on the starter ('none' to skip)")
    p.add_argument("--parity-samples", type=int, default=4, help="samples per validation window")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = p.parse_args(argv)
    try:
        set_threads(args.threads)
        parity = [] if args.parity.strip().lower() == "none" else _specs(args.parity)
        for spec in _specs(args.samplers) + parity:
            parse_sampler(spec, SamplerConfig())
        result = run_bench(_specs(args.configs), args.frames, args.device, args.full, _specs(args.samplers),
                           args.repeats, parity, args.parity_samples)
    except (ConfigError, ValueError) as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0
