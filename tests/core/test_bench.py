from pathlib import Path

import pytest
import torch

from model_core.research import bench
from model_core.config import ConfigError, ModelConfig, SamplerConfig, load_config
from model_core.model import ReMoS
from model_core.sampler import ReactionSampler
from model_core.skeleton import preset

REPO = Path(__file__).resolve().parents[2]


def test_sampler_specs_parse_and_bad_ones_say_how_to_write_them():
    cfg = bench.parse_sampler("dpmpp2m-10:bfloat16", SamplerConfig())
    assert (cfg.method, cfg.steps, cfg.precision) == ("dpmpp2m", 10, "bfloat16")
    assert bench.sampler_label(cfg) == "DPMPP2M-10 bf16"
    assert bench.sampler_label(bench.parse_sampler("ddpm-500", SamplerConfig())) == "DDPM-500"
    with pytest.raises(ConfigError, match="METHOD-STEPS"):
        bench.parse_sampler("euler-10", SamplerConfig())


def test_counted_flops_match_the_closed_form():
    """One body step of a 1-layer model: every Linear and both attentions, nothing missing."""
    d, f, n, joints = 32, 64, 6, preset("cmu").num_body
    cfg = load_config("cpu")
    cfg = type(cfg)(**{**cfg.__dict__, "model": ModelConfig(d_model=d, decoder_layers=1, encoder_layers=1,
                                                             heads=4, ffn=f, dropout=0.0)})
    model = ReMoS.from_config(cfg, preset("cmu"), window=n).eval()
    tokens = n * joints
    linear = 2 * tokens * (3 * d            # in_proj
                           + 4 * d * d      # self-attention q, k, v, out
                           + 2 * d * d      # cross-attention q, out (k, v cached per window)
                           + 2 * d * f      # FFN
                           + d * d + d * 3)  # head
    attention = 2 * (4 * tokens * tokens * d)
    assert bench.step_flops(model, n)["body"] == linear + attention


@pytest.mark.filterwarnings("ignore:sampler.precision = 'bfloat16'")
def test_bench_rows_keep_the_schema_and_add_the_machine_fraction():
    before = torch.get_num_threads()
    result = bench.run_bench(["cpu"], 12, "cpu", False, samplers=["dpmpp2m-2", "ddim-2:bfloat16"],
                             repeats=1, parity=None)
    torch.set_num_threads(before)
    assert result["machine"]["matmul_peak_gflops"] > 0
    for row in result["rows"]:
        assert {"config", "skeleton", "body_params", "hand_params", "sampler", "seconds", "peak_mib",
                "extrapolated"} <= set(row)
        assert row["body_ms_per_step"] > 0 and row["hand_ms_per_step"] > 0
        assert row["gflop_per_step"] > 0 and row["gflops"] > 0
        assert row["peak_fraction"] == pytest.approx(row["gflops"] / result["machine"]["matmul_peak_gflops"])
        # two steps, one network call per stage each (counted): the window's FLOPs at the row's own peak
        assert (row["body_calls"], row["hand_calls"]) == (2, 2)
        assert row["window_gflop"] == pytest.approx(2 * row["gflop_per_step"])
        peak = result["machine"]["matmul_peak_gflops"]
        if "bf16" in row["sampler"]:
            peak = max(peak, result["machine"]["matmul_peak_bf16_gflops"])
        assert row["at_peak_s"] == pytest.approx(row["window_gflop"] / peak)
    assert "| DPMPP2M-2 |" in bench.format_table(result)
    floor = result["attention"]["cpu"]   # the attention kernels alone, a floor under every row
    assert floor["tokens"] == 12 * preset("cmu").num_body and floor["calls_per_step"] == 4
    assert not floor["factorized"]
    assert floor["fp32_step_ms"] > 0 and floor["fp32_window_s"] == pytest.approx(floor["fp32_step_ms"] * 50 / 1000)
    assert "attention kernels alone" in bench.format_table(result)


def test_the_bench_counts_every_network_call_the_guided_passes_included():
    """Reaction strength 1: one body and one hand call per step; strength 0.5 on the body (the
    starter's): the body's network runs twice per step (with the actor and "no actor"), the
    hands' once; the counts come from the calls themselves, and the window's FLOPs follow them."""
    cfg = load_config("cpu")
    cfg = type(cfg)(**{**cfg.__dict__, "model": ModelConfig(**{**cfg.model.__dict__, "null_actor": True})})
    model = ReMoS.from_config(cfg, preset("cmu"), window=8).eval()
    actor = bench._bench_actor(model, 8)
    counted = {}
    for label, sampler in (("plain", SamplerConfig(method="ddim", steps=3, window_overlap=2)),
                           ("guided", SamplerConfig(method="ddim", steps=3, window_overlap=2, reaction_strength=0.5,
                                                    hand_reaction_strength=1.0))):
        with bench.counting_network_calls(model) as calls:
            ReactionSampler(model, sampler, "cpu").run(actor, seed=0).run_to_end()
        counted[label] = {stage: c["calls"] for stage, c in calls.items()}
    assert counted == {"plain": {"body": 3, "hand": 3}, "guided": {"body": 6, "hand": 3}}
    assert "denoise" not in model.body.__dict__          # the counter is gone afterwards
    flops = {"body": 1000, "hand": 10}
    assert bench.window_flops(flops, {"body": {"calls": 6, "windows": 6}, "hand": {"calls": 3, "windows": 3}}) == \
        6 * 1000 + 3 * 10
    m = bench.time_sampling(model, "ddim", 3, 8, "cpu")
    assert (m["body_calls"], m["hand_calls"]) == (3, 3)   # the cpu config samples at strength 1


def test_the_attention_floor_follows_the_models_attention_layout():
    cfg = load_config(REPO / "experiments" / "configs" / "cpu_factorized.toml")
    model = ReMoS.from_config(cfg, preset("cmu"), window=10)
    j = preset("cmu").num_body
    # per decoder layer: self (frames of joints, joints of frames), then cross (the same)
    assert bench.attention_calls(model, 10) == [(10, j), (j, 10)] * 2 * cfg.model.decoder_layers
    floor = bench.attention_floor(model, 10, repeats=1)
    assert floor["factorized"] and floor["calls_per_step"] == 4 * cfg.model.decoder_layers
    full = ReMoS.from_config(load_config("cpu"), preset("cmu"), window=10)
    assert bench.attention_calls(full, 10) == [(1, 10 * j)] * 2 * cfg.model.decoder_layers
