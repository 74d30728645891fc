"""Bad inputs to `python -m model_core generate` / `train`: each exits with the promised code and one
line naming the problem, prints no traceback, and leaves every input and earlier output byte-identical.

Most cases run in-process through the real entry point (`model_core.__main__.main`); the ones
about memory, the disk and the process boundary run a child process, with its own peak memory
(ru_maxrss from wait4) bounded and an address-space limit so a runaway allocation fails fast.
The disk-full case is real: the child runs under RLIMIT_FSIZE, so the kernel refuses the write.
"""
from __future__ import annotations

import hashlib
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from bvh_variants import chain_bvh

from model_core import __main__ as cli
from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
from model_core.safe_io import OutputError, atomic_outputs
from model_core.skeleton import preset

REPO = Path(__file__).resolve().parents[2]
STARTER = REPO / "model_core" / "checkpoints" / "remos_cmu_starter.pt"
SKEL = preset("cmu")
CHILD_ADDRESS_SPACE = 3 * 1024 ** 3     # a generate run with the starter needs < 1 GiB
CHILD_PEAK_RSS_MB = 1024


# ---- inputs ------------------------------------------------------------------------------------
def _cut_bvh(text: str, frames: int, frame_time: str | None = None) -> str:
    head, _, tail = text.partition("MOTION")
    lines = tail.strip().splitlines()
    return (head + "MOTION\n" + f"Frames: {frames}\n" + f"Frame Time: {frame_time or lines[1].split(':')[1].strip()}\n"
            + "\n".join(lines[2:2 + frames]) + "\n")


@pytest.fixture(scope="module")
def inputs(cmu_pair_dir, tmp_path_factory) -> dict:
    """Tiny real inputs: 40 and 8 frames of the CMU actor (BVH), an .npz clip, the starter checkpoint."""
    folder = tmp_path_factory.mktemp("fault_inputs")
    text = (cmu_pair_dir / "a.bvh").read_text()
    small = folder / "actor.bvh"
    small.write_text(_cut_bvh(text, 40))
    positions = joint_positions_for(SKEL, read_bvh(small), CMU_UNIT_M)
    npz = folder / "actor.npz"
    np.savez(npz, positions=positions, fps=120.0, skeleton=json.dumps(SKEL.describe()))
    assert STARTER.is_file(), f"the shipped starter checkpoint {STARTER} is missing"
    return {"text": text, "bvh": small, "npz": npz, "positions": positions, "folder": folder}


def _tree_hashes(*roots: Path) -> dict[str, str]:
    out = {}
    for root in roots:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for path in files:
            out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def _checkpoint(tmp_path: Path, name: str, edit) -> Path:
    payload = torch.load(STARTER, map_location="cpu", weights_only=True)
    edit(payload)
    path = tmp_path / name
    torch.save(payload, path)
    return path


# ---- running -----------------------------------------------------------------------------------
class Ran:
    def __init__(self, code: int, err: str, out: str, peak_mb: float | None = None):
        self.code, self.err, self.out, self.peak_mb = code, err, out, peak_mb

    @property
    def error_line(self) -> str:
        lines = [line for line in self.err.strip().splitlines() if line.strip()]
        return lines[-1] if lines else ""


def _in_process(argv: list[str], capsys) -> Ran:
    code = cli.main(argv)
    captured = capsys.readouterr()
    return Ran(code, captured.err, captured.out)


def _spawn(command: list[str], **kwargs) -> subprocess.Popen:
    """Popen, retried while the machine is too busy to fork (EAGAIN), as on a loaded CI runner."""
    for attempt in range(60):
        try:
            return subprocess.Popen(command, **kwargs)
        except BlockingIOError:
            time.sleep(min(0.05 * 2 ** attempt, 1.0))
    return subprocess.Popen(command, **kwargs)


def _child(argv: list[str], tmp_path: Path, file_size: int | None = None, timeout: float = 120,
           script: str | None = None) -> Ran:
    """Run `python -m model_core ARGV` (or `python -c SCRIPT ARGV`) in a child; returns its exit code,
    output and peak RSS."""
    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (CHILD_ADDRESS_SPACE, CHILD_ADDRESS_SPACE))
        if file_size is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # a write past the limit fails with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size, file_size))

    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out_path, err_path = tmp_path / "child.out", tmp_path / "child.err"
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        command = [sys.executable, "-m", "model_core"] if script is None else [sys.executable, "-c", script]
        proc = _spawn(command + argv, stdout=out, stderr=err, env=env, cwd=tmp_path, preexec_fn=limits)
        try:
            _pid, status, usage = os.wait4(proc.pid, 0)
        finally:
            proc.returncode = 0  # reaped above
    text_err, text_out = err_path.read_text(), out_path.read_text()
    out_path.unlink()
    err_path.unlink()
    return Ran(os.waitstatus_to_exitcode(status), text_err, text_out, usage.ru_maxrss / 1024)


def _assert_one_line_failure(ran: Ran, code: int, *needles: str, sampled: bool = False) -> None:
    assert ran.code == code, (ran.code, ran.err)
    assert "Traceback" not in ran.err and "Traceback" not in ran.out, ran.err
    errors = [line for line in ran.err.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, ran.err
    assert ran.error_line == errors[0], ran.err
    for needle in needles:
        assert needle in ran.error_line, (needle, ran.error_line)
    if not sampled:
        assert "window 1/" not in ran.err, "sampling started before the bad input was noticed"


# the settings that are no flags of their own: `--set KEY=VALUE`
_AS_SETTINGS = {"--steps": "sampler.steps", "--sampler": "sampler.method", "--guidance": "sampler.guidance",
                "--key-falloff": "sampler.constraint_falloff", "--threads": "threads",
                "--max-minutes": "limits.max_minutes", "--max-variations": "limits.max_variations",
                "--max-memory-gb": "limits.max_memory_gb"}
_RENAMED = {"--checkpoint": "--model", "--pin-joints": "--pin", "--pin-from": "--reactor-from"}


def _cli_words(argv: list[str]) -> list[str]:
    """Old-style flags in the words of the generate parser in use (`--set KEY=VALUE` where it has it)."""
    from model_core.cli.generate import parser

    known = parser()._option_string_actions
    if "--set" not in known:
        return argv
    out, i = [], 0
    while i < len(argv):
        word = argv[i]
        if word in _AS_SETTINGS and word not in known and i + 1 < len(argv):
            out += ["--set", f"{_AS_SETTINGS[word]}={argv[i + 1]}"]
            i += 2
            continue
        out.append(_RENAMED.get(word, word) if word not in known else word)
        i += 1
    return out


def _generate(inputs, tmp_path, *extra: str, actor: Path | None = None, out: Path | None = None) -> list[str]:
    """generate argv; later repeats of an option (e.g. --steps) win, as in argparse."""
    return _cli_words(["generate", "--actor", str(actor or inputs["bvh"]), "--out",
                       str(out or tmp_path / "reactor.bvh"), "--steps", "1", "--device", "cpu", *extra])


# ---- every case: the exit code, one line, nothing changed --------------------------------------
def _bvh_scaled(text: str, factor: float) -> str:
    head, sep, tail = text.partition("MOTION")
    lines = []
    for line in head.splitlines():
        parts = line.split()
        if parts and parts[0] == "OFFSET":
            line = line[:line.index("OFFSET")] + "OFFSET " + " ".join(str(float(v) * factor) for v in parts[1:])
        lines.append(line)
    return "\n".join(lines) + "\n" + sep + tail


def _bvh_with_nan(text: str, frame: int) -> str:
    lines = text.splitlines()
    row_at = lines.index("MOTION") + 3 + frame
    row = lines[row_at].split()
    row[10] = "nan"
    lines[row_at] = " ".join(row)
    return "\n".join(lines) + "\n"


def _cases(inputs, tmp_path) -> dict:
    """name -> (make argv (creates its files in tmp_path), exit code, words the message must contain)."""
    text, bvh = inputs["text"], inputs["bvh"]
    cases = {}

    def bvh_file(name: str, content: str) -> Path:
        (tmp_path / name).write_text(content)
        return tmp_path / name

    def npz_file(name: str, **fields) -> Path:
        data = dict(positions=inputs["positions"], fps=120.0, skeleton=json.dumps(SKEL.describe()))
        data.update(fields)
        np.savez(tmp_path / name, **data)
        return tmp_path / name

    def linked(kind: str) -> Path:
        link = tmp_path / f"{kind}.bvh"
        (os.symlink if kind == "symlink" else os.link)(bvh, link)
        return link

    def add(name, make, needles, code=2):
        cases[name] = (make, code, tuple(needles))

    g = lambda *extra, **kw: lambda: _generate(inputs, tmp_path, *extra, **kw)  # noqa: E731
    # the output
    add("out is the actor", g(out=bvh), ["is the actor file", "another output"])
    add("out is a symlink to the actor", lambda: _generate(inputs, tmp_path, out=linked("symlink")), ["is the actor file"])
    add("out is a hardlink to the actor", lambda: _generate(inputs, tmp_path, actor=linked("hardlink"), out=bvh),
        ["is the actor file"])
    add("out is the pin file", g("--pin-joints", "LeftHand", "--pin-from", str(inputs["npz"]), out=inputs["npz"]),
        ["is the --reactor-from file"])
    add("out is a directory", lambda: (tmp_path / "folder.bvh").mkdir() or _generate(
        inputs, tmp_path, out=tmp_path / "folder.bvh"), ["is a directory"])
    add("out under a file", g(out=bvh / "reactor.bvh"), ["is a file, not a folder"])
    # arguments
    add("steps 501", g("--steps", "501"), ["sampler.steps (denoising steps) must be from 1 to 500"])
    add("steps 0", g("--steps", "0"), ["sampler.steps must be at least 1"])
    add("ddpm with steps", g("--sampler", "ddpm", "--steps", "7"), ["ddpm always runs all 500 steps",
                                                                    "sampler.steps=7"])
    add("seed 2^63", g("--seed", str(2 ** 63)), ["--seed must be a whole number from 0"])
    add("seed -1", g("--seed", "-1"), ["--seed must be a whole number from 0"])
    for value in ("nan", "inf", "-1"):
        add(f"guidance {value}", g("--guidance", value), ["sampler.guidance must be a finite number >= 0"])
    add("variations 1000", g("--variations", "1000"), ["--variations 1000", "--set limits.max_variations=K"])
    add("variations 0", g("--variations", "0"), ["--variations must be a whole number of at least 1"])
    add("memory limit", g("--max-memory-gb", "0.0001"), ["GiB of memory", "--set limits.max_memory_gb=G"])
    add("max minutes", g("--max-minutes", "0.001"), ["over the 0.001 min limit", "--set limits.max_minutes=M"])
    # BVH fields
    for value in ("nan", "inf", "-0.01", "0", "1000000", "1000"):
        add(f"Frame Time {value}", (lambda v: lambda: _generate(inputs, tmp_path, actor=bvh_file(
            f"ft_{v}.bvh", _cut_bvh(text, 8, v))))(value), ["Frame Time", "seconds-per-frame"])
    add("NaN at file frame 100", lambda: _generate(inputs, tmp_path, actor=bvh_file(
        "nan100.bvh", _bvh_with_nan(_cut_bvh(text, 120), 100))), ["frame 100 (counting from 0)"])
    add("frames 0", lambda: _generate(inputs, tmp_path, actor=bvh_file("f0.bvh", _cut_bvh(text, 0))), ["no frames"])
    add("channel count", lambda: _generate(inputs, tmp_path, actor=bvh_file(
        "chan.bvh", _cut_bvh(text, 8).replace("CHANNELS 6", "CHANNELS 60", 1))), ["declares 60 channels"])
    add("BVH 1500 deep", lambda: _generate(inputs, tmp_path, actor=bvh_file("deep.bvh", chain_bvh(1500, root="Hips", frames=2))),
        ["nested 257 deep", "damaged"])
    for name, mapping, needles in (
            ("mapping Hips and Head swapped", {"Hips": "Head", "Head": "Hips"}, ["no plausible body", "Hips"]),
            ("mapping one bone two joints", {"LeftForeArm": "LeftArm"}, ["stands for", "LeftArm, LeftForeArm"]),
            ("mapping six joints on Hips", {j: "Hips" for j in ("Spine", "Spine1", "LeftUpLeg", "RightUpLeg", "Neck")},
             ["the head of 'Hips' stands for"])):
        add(name, (lambda n, m: lambda: (tmp_path / f"{n}.json").write_text(json.dumps(m)) and _generate(
            inputs, tmp_path, "--mapping", str(tmp_path / f"{n}.json")))(name.replace(" ", "_"), mapping), needles)
    add("mapping nested 100000 deep", lambda: (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
        and _generate(inputs, tmp_path, "--mapping", str(tmp_path / "deep.json")), ["nests 100000 levels deep"])
    add("BVH scaled x1000", lambda: _generate(inputs, tmp_path, actor=bvh_file(
        "km.bvh", _bvh_scaled(_cut_bvh(text, 8), 1000.0))), ["m tall", "--bvh-scale"])
    # .npz fields
    for name, value in (("nan", np.nan), ("inf", np.inf), ("0", 0.0)):
        add(f"npz fps {name}", (lambda n, v: lambda: _generate(inputs, tmp_path, actor=npz_file(
            f"fps_{n}.npz", fps=v)))(name, value), ["fps"])
    add("npz 0 frames", lambda: _generate(inputs, tmp_path, actor=npz_file(
        "empty.npz", positions=np.zeros((0, SKEL.num_joints, 3)))), ["no frames"])
    nan_positions = inputs["positions"].copy()
    nan_positions[30, 5] = np.nan
    add("npz NaN at file frame 30", lambda: _generate(inputs, tmp_path, actor=npz_file("nan30.npz", positions=nan_positions)),
        ["file frame 30", f"joint {SKEL.joint_names[5]!r}"])
    add("npz that is text", lambda: bvh_file("text.npz", "positions,fps\n1,2\n") and _generate(
        inputs, tmp_path, actor=tmp_path / "text.npz"), ["is a text file, not an .npz archive"])

    # checkpoint fields
    def setter(key, value):
        return lambda p: p.__setitem__(key, value)

    def nan_weight(p):
        next(v for v in p["state_dict"].values() if v.is_floating_point()).fill_(float("nan"))

    for name, edit, needles in (
            ("fps thirty", setter("fps", "thirty"), ["fps must be a number, not 'thirty'"]),
            ("fps 0", setter("fps", 0.0), ["fps is 0, outside"]),
            ("fps nan", setter("fps", float("nan")), ["fps must be a finite number"]),
            ("window 100000", setter("window", 100_000), ["window is 100000"]),
            ("d_model huge", lambda p: p["config"]["model"].__setitem__("d_model", 10 ** 7), ["model.d_model"]),
            ("NaN weights", nan_weight, ["weights hold NaN"]),
            ("state_dict a list", setter("state_dict", [1, 2, 3]), ["weights are a list, not a table"]),
            ("body_std 1e30", lambda p: p["state_dict"]["body_std"].fill_(1e30), ["statistics body_std", "1e+30"]),
            ("body_mean inf", lambda p: p["state_dict"]["body_mean"].fill_(float("inf")), ["weights hold NaN or inf"]),
            ("DDPM 100000 steps", lambda p: (p["config"]["diffusion"].__setitem__("steps", 100_000),
                                             p["config"]["sampler"].__setitem__("method", "ddpm")),
             ["100000 diffusion steps"]),
            ("falloff 1e9", lambda p: p["config"]["sampler"].__setitem__("constraint_falloff", 10 ** 9),
             ["sampler.constraint_falloff", "outside its range"])):
        add(f"checkpoint {name}", (lambda n, e: lambda: _generate(inputs, tmp_path, "--checkpoint", str(
            _checkpoint(tmp_path, f"ck_{n.replace(' ', '_')}.pt", e))))(name, edit), needles)
    return cases


CASE_NAMES = ["out is the actor", "out is a symlink to the actor", "out is a hardlink to the actor", "out is the pin file",
              "out is a directory", "out under a file", "steps 501", "steps 0", "ddpm with steps", "seed 2^63", "seed -1",
              "guidance nan", "guidance inf", "guidance -1", "variations 1000", "variations 0", "memory limit",
              "max minutes", *[f"Frame Time {v}" for v in ("nan", "inf", "-0.01", "0", "1000000", "1000")],
              "NaN at file frame 100", "frames 0", "channel count", "BVH 1500 deep", "mapping Hips and Head swapped", "mapping one bone two joints",
              "mapping six joints on Hips", "mapping nested 100000 deep", "BVH scaled x1000", "npz fps nan", "npz fps inf",
              "npz fps 0", "npz 0 frames", "npz NaN at file frame 30", "npz that is text", "checkpoint fps thirty", "checkpoint fps 0",
              "checkpoint fps nan", "checkpoint window 100000", "checkpoint d_model huge", "checkpoint NaN weights",
              "checkpoint state_dict a list", "checkpoint body_std 1e30", "checkpoint body_mean inf",
              "checkpoint DDPM 100000 steps", "checkpoint falloff 1e9"]


def test_case_table_is_complete(inputs, tmp_path):
    assert list(_cases(inputs, tmp_path)) == CASE_NAMES


@pytest.mark.parametrize("name", CASE_NAMES)
def test_bad_input_exits_2_with_one_line_and_changes_nothing(name, inputs, tmp_path, capsys):
    (tmp_path / "reactor.bvh").write_text("an earlier output the user keeps\n")
    make, code, needles = _cases(inputs, tmp_path)[name]
    argv = make()
    before = _tree_hashes(tmp_path, inputs["folder"], STARTER)
    ran = _in_process(argv, capsys)
    _assert_one_line_failure(ran, code, *needles)
    assert ran.error_line.startswith("generate: error: "), ran.error_line
    assert _tree_hashes(tmp_path, inputs["folder"], STARTER) == before, "a failed run changed or left files"


def test_non_finite_results_name_the_stage(inputs, tmp_path, capsys):
    """Finite but huge weights overflow inside the body network: refused after sampling, nothing written."""
    def blow_up(payload):
        for name, value in payload["state_dict"].items():
            if name.startswith("body.") and value.is_floating_point() and value.ndim == 2:
                value.mul_(1e30)
    ck = _checkpoint(tmp_path, "overflow.pt", blow_up)
    (tmp_path / "reactor.bvh").write_text("earlier\n")
    before = _tree_hashes(tmp_path, inputs["folder"])
    ran = _in_process(_generate(inputs, tmp_path, "--checkpoint", str(ck)), capsys)
    assert ran.code == 2 and "Traceback" not in ran.err, ran.err
    assert "the body stage produced NaN or inf" in ran.error_line and "file frame" in ran.error_line, ran.error_line
    assert _tree_hashes(tmp_path, inputs["folder"]) == before


# ---- memory, disk and the process boundary: child processes -------------------------------------
def test_huge_frame_time_fails_fast_in_bounded_memory(inputs, tmp_path):
    actor = tmp_path / "huge_ft.bvh"
    actor.write_text(_cut_bvh(inputs["text"], 8, "1000000"))
    assert actor.stat().st_size < 12_000   # the 11 KB file
    ran = _child(_generate(inputs, tmp_path, actor=actor), tmp_path)
    _assert_one_line_failure(ran, 2, "Frame Time 1e+06")
    assert ran.peak_mb < CHILD_PEAK_RSS_MB, f"peak {ran.peak_mb:.0f} MB"


@pytest.mark.parametrize("what", ["window 100000", "variations 1000"])
def test_huge_requests_are_refused_in_bounded_memory(what, inputs, tmp_path):
    if what == "window 100000":
        ck = _checkpoint(tmp_path, "wide.pt", lambda p: p.__setitem__("window", 100_000))
        argv, needle = _generate(inputs, tmp_path, "--checkpoint", str(ck)), "window is 100000"
    else:
        argv, needle = _generate(inputs, tmp_path, "--variations", "1000", out=tmp_path / "r.bvh"), "limits.max_variations"
    ran = _child(argv, tmp_path)
    _assert_one_line_failure(ran, 2, needle)
    assert ran.peak_mb < CHILD_PEAK_RSS_MB, f"peak {ran.peak_mb:.0f} MB"
    assert sorted(p.name for p in tmp_path.iterdir()) == (["wide.pt"] if what == "window 100000" else [])


def test_disk_full_keeps_the_earlier_output(inputs, tmp_path, capsys):
    """A real write failure (RLIMIT_FSIZE) on the second run: the first run's output survives."""
    out = tmp_path / "reactor.bvh"
    first = _in_process(_generate(inputs, tmp_path, out=out), capsys)
    assert first.code == 0, first.err
    earlier = out.read_bytes()
    assert read_bvh(out).num_frames == 40
    ran = _child(_generate(inputs, tmp_path, "--seed", "7", out=out), tmp_path, file_size=len(earlier) // 2)
    _assert_one_line_failure(ran, 2, "could not write", "reactor.bvh", "untouched", sampled=True)
    assert "window 1/" in ran.err   # it did sample; only the write failed
    assert out.read_bytes() == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reactor.bvh"], "a temporary file was left behind"


def test_train_config_errors_exit_2(tmp_path, capsys):
    configs = {"nan.toml": ("base = 'cpu'\n[sampler]\nguidance = nan\n", "sampler.guidance must be a finite number"),
               "type.toml": ("base = 'cpu'\n[train]\nlr = 'fast'\n", "[train].lr must be a number"),
               "data.toml": ("base = 'cpu'\n[data]\nroot = '/nonexistent/pairs'\n", "data.root '/nonexistent/pairs'")}
    for name, (text, needle) in configs.items():
        (tmp_path / name).write_text(text)
        ran = _in_process(["train", "--config", str(tmp_path / name), "--out", str(tmp_path / "run"), "--steps", "1"],
                          capsys)
        _assert_one_line_failure(ran, 2, "train: error:", needle)
    ran = _in_process(["train", "--config", "no_such_config"], capsys)
    _assert_one_line_failure(ran, 2, "no config named 'no_such_config'")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(configs), "a failed run wrote files"


def test_unexpected_errors_exit_1_with_a_debug_hint(monkeypatch, capsys):
    def broken(_argv):
        raise RuntimeError("something deep\nbroke")

    monkeypatch.setitem(cli.COMMANDS, "generate", broken)
    ran = _in_process(["generate"], capsys)
    assert ran.code == 1 and ran.err.count("\n") == 1, ran.err
    assert ran.error_line == ("generate: unexpected error: RuntimeError: something deep broke "
                              "(rerun with --debug for the traceback)")
    with pytest.raises(RuntimeError, match="something deep"):
        cli.main(["--debug", "generate"])


# ---- the mechanisms directly -------------------------------------------------------------------
def test_atomic_outputs_leave_targets_untouched_on_failure(tmp_path):
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    a.write_text("old a")
    with pytest.raises(ZeroDivisionError):
        with atomic_outputs([a, b]) as (fa, fb):
            fa.write(b"new a")
            fb.write(b"new")
            1 / 0
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh"]
    with atomic_outputs([a, b]) as (fa, fb):
        fa.write(b"new a")
        fb.write(b"new b")
        assert a.read_text() == "old a"      # nothing is in place until every file is complete
    assert a.read_text() == "new a" and b.read_text() == "new b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh", "b.bvh"]


# ---- outputs: all replaced or none ----------------------------------------------------------------
def _listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


def _old_outputs(folder: Path) -> dict[Path, tuple[bytes, int]]:
    """Three targets: two earlier files (modes 0644 and 0640) and one that does not exist yet."""
    a, b = folder / "out_1.bvh", folder / "out_2.bvh"
    a.write_bytes(b"old 1")
    b.write_bytes(b"old 2")
    os.chmod(a, 0o644)
    os.chmod(b, 0o640)
    return {a: (b"old 1", 0o644), b: (b"old 2", 0o640)}


def _unchanged(folder: Path, old: dict[Path, tuple[bytes, int]], listing: list[str]) -> None:
    assert _listing(folder) == listing, "a file was added or left behind"
    for path, (data, mode) in old.items():
        assert path.read_bytes() == data and (path.stat().st_mode & 0o777) == mode, path


@pytest.mark.parametrize("fail_at", range(1, 6))
def test_a_failed_rename_at_any_point_replaces_no_output(fail_at, tmp_path, monkeypatch):
    """The n-th rename of a 3-output transaction fails (an immutable file, a rename across devices):
    every earlier file is back, byte for byte and mode, no new file stands, no temp file is left."""
    old = _old_outputs(tmp_path)
    targets = [tmp_path / f"out_{k}.bvh" for k in (1, 2, 3)]
    listing = _listing(tmp_path)
    real, calls = os.replace, []

    def replace(source, target):
        calls.append((source, target))
        if len(calls) == fail_at:
            raise OSError(18, "Invalid cross-device link")
        return real(source, target)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError) as info:
        with atomic_outputs(targets) as handles:
            for handle in handles:
                handle.write(b"new")
    assert "untouched" in str(info.value)
    _unchanged(tmp_path, old, listing)
    monkeypatch.setattr(os, "replace", real)
    with atomic_outputs(targets) as handles:   # and the same transaction, unhindered, replaces all
        for handle in handles:
            handle.write(b"new")
    assert [t.read_bytes() for t in targets] == [b"new"] * 3


def test_new_outputs_follow_the_umask_and_replaced_ones_keep_their_mode(tmp_path):
    old = _old_outputs(tmp_path)
    previous = os.umask(0o022)
    try:
        with atomic_outputs([tmp_path / f"out_{k}.bvh" for k in (1, 2, 3)]) as handles:
            for handle in handles:
                handle.write(b"new")
    finally:
        os.umask(previous)
    assert [(p.stat().st_mode & 0o777) for p in old] == [0o644, 0o640]
    assert (tmp_path / "out_3.bvh").stat().st_mode & 0o777 == 0o644


_SWAP_CHILD = """
import os, signal, sys
from pathlib import Path
from model_core import safe_io
folder, action, at = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
real, calls = os.replace, [0]
def replace(source, target):
    calls[0] += 1
    if calls[0] == at:
        os.kill(os.getpid(), getattr(signal, action))
    return real(source, target)
os.replace = replace
try:
    with safe_io.atomic_outputs([folder / f"out_{k}.bvh" for k in (1, 2, 3)]) as handles:
        for handle in handles:
            handle.write(b"new")
except KeyboardInterrupt:
    print("interrupted after", [(folder / f"out_{k}.bvh").read_bytes() for k in (1, 2)])
    sys.exit(130)
"""


@pytest.mark.parametrize("action,at", [("SIGINT", 2), ("SIGTERM", 2), ("SIGINT", 4), ("SIGTERM", 5)])
def test_a_signal_during_the_renames_waits_until_all_are_in_place(action, at, tmp_path):
    """SIGINT/SIGTERM while the outputs are renamed into place: all three are replaced, then the
    signal takes effect (never 2 of 3)."""
    _old_outputs(tmp_path)
    ran = _child([str(tmp_path), action, str(at)], tmp_path, script=_SWAP_CHILD)
    assert ran.code == 130, (ran.code, ran.err)
    assert [(tmp_path / f"out_{k}.bvh").read_bytes() for k in (1, 2, 3)] == [b"new"] * 3
    assert _listing(tmp_path) == ["out_1.bvh", "out_2.bvh", "out_3.bvh"]


@pytest.mark.parametrize("at", range(1, 6))
def test_a_kill_during_the_renames_is_rolled_back_by_the_next_run(at, tmp_path):
    """kill -9 at the n-th rename: the next run into that folder puts every earlier file back and
    removes what the killed run left (and only that: the user's look-alike files stay)."""
    old = _old_outputs(tmp_path)
    mine = {".out_1.bvh.tmp": b"user 1", ".out_1.bvh.x1y2z3w4.part": b"user 2", "out_1.bvh.remos-old": b"user 3"}
    for name, data in mine.items():
        (tmp_path / name).write_bytes(data)
    listing = _listing(tmp_path)
    ran = _child([str(tmp_path), "SIGKILL", str(at)], tmp_path, script=_SWAP_CHILD)
    assert ran.code == -signal.SIGKILL, (ran.code, ran.err)
    with atomic_outputs([tmp_path / "other.bvh"]) as (handle,):   # a later run, another output
        handle.write(b"other")
    _unchanged(tmp_path, old, sorted(listing + ["other.bvh"]))
    assert all((tmp_path / name).read_bytes() == data for name, data in mine.items())


def test_kill_after_the_temp_file_appears_leaves_nothing_a_later_run_keeps(tmp_path):
    """A run killed while writing leaves hidden temp files; the next run into that folder removes them."""
    _old_outputs(tmp_path)
    script = _SWAP_CHILD.replace("handle.write(b\"new\")", "handle.write(b\"new\"); handle.flush(); "
                                 "os.kill(os.getpid(), signal.SIGKILL)")
    ran = _child([str(tmp_path), "SIGKILL", "99"], tmp_path, script=script)
    assert ran.code == -signal.SIGKILL
    assert len(_listing(tmp_path)) > 2, "the killed run left no temp file: the test tests nothing"
    with atomic_outputs([tmp_path / "out_1.bvh"]) as (handle,):
        handle.write(b"later")
    assert _listing(tmp_path) == ["out_1.bvh", "out_2.bvh"]
    assert (tmp_path / "out_1.bvh").read_bytes() == b"later"


def test_set_defaults_never_touches_a_users_tmp_file_and_says_a_full_disk(tmp_path):
    """`set-defaults` writes through a unique temp name: a user's `<checkpoint>.tmp` stays, and on a
    full disk it exits 2 with one line, the checkpoint byte-identical, nothing left."""
    ck = tmp_path / "model.pt"
    ck.write_bytes(STARTER.read_bytes())
    os.chmod(ck, 0o640)
    users = tmp_path / "model.pt.tmp"
    users.write_bytes(b"the user's own file")
    before = _tree_hashes(tmp_path)
    ran = _child(["set-defaults", str(ck), "--sampler", "reaction_strength=0.5"], tmp_path,
                 file_size=ck.stat().st_size // 2)
    _assert_one_line_failure(ran, 2, "could not write", "model.pt", "untouched", sampled=True)
    assert _tree_hashes(tmp_path) == before and _listing(tmp_path) == ["model.pt", "model.pt.tmp"]
    ran = _child(["set-defaults", str(ck), "--sampler", "reaction_strength=0.5"], tmp_path)
    assert ran.code == 0, ran.err
    assert users.read_bytes() == b"the user's own file" and ck.stat().st_mode & 0o777 == 0o640
    assert _listing(tmp_path) == ["model.pt", "model.pt.tmp"]


def test_npz_output_on_a_full_disk_is_one_line(inputs, tmp_path):
    out = tmp_path / "reactor.npz"
    out.write_bytes(b"earlier")
    ran = _child(_generate(inputs, tmp_path, "--variations", "4", out=out), tmp_path, file_size=20_000)
    _assert_one_line_failure(ran, 2, "could not write", "reactor.npz", sampled=True)
    assert "Exception ignored" not in ran.err and "ValueError" not in ran.err, ran.err
    assert out.read_bytes() == b"earlier" and _listing(tmp_path) == ["reactor.npz"]


def test_interrupt_during_the_renames_of_a_run_says_what_was_written(inputs, tmp_path, capsys, monkeypatch):
    """Ctrl+C while a 3-variation run renames its outputs: all three are written and the message says so."""
    for k in (1, 2, 3):
        (tmp_path / f"reactor_{k}.bvh").write_text("earlier\n")
    real, calls = os.replace, []

    def replace(source, target):
        calls.append(target)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return real(source, target)

    monkeypatch.setattr(os, "replace", replace)
    ran = _in_process(_generate(inputs, tmp_path, "--variations", "3"), capsys)
    assert ran.code == 130, ran.err
    assert all(read_bvh(tmp_path / f"reactor_{k}.bvh").num_frames == 40 for k in (1, 2, 3))
    assert "interrupted after every output was written" in ran.error_line and "none was changed" not in ran.err
    assert _listing(tmp_path) == ["reactor_1.bvh", "reactor_2.bvh", "reactor_3.bvh"]


# ---- resources checked before they are taken: child processes, peak memory bounded ---------------
REFUSED_PEAK_MB = 1536    # every refused input: under 1.5 GiB at its peak


def _huge_npz(path: Path, frames: int) -> None:
    """A real .npz whose `positions` (frames, 31, 3) float64 inflate to frames * 744 bytes (zeros:
    a few MB on disk), written in chunks so the test never holds the array."""
    import zipfile

    header = {"descr": "<f8", "fortran_order": False, "shape": (frames, SKEL.num_joints, 3)}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        with archive.open("positions.npy", "w", force_zip64=True) as member:
            np.lib.format.write_array_header_1_0(member, header)
            chunk = bytes(SKEL.num_joints * 3 * 8 * 10_000)
            for _ in range(frames // 10_000):
                member.write(chunk)
        for name, value in (("fps", np.float64(120.0)), ("skeleton", np.array(json.dumps(SKEL.describe())))):
            with archive.open(f"{name}.npy", "w") as member:
                np.lib.format.write_array(member, np.asanyarray(value))


def test_an_npz_that_inflates_past_the_limit_is_refused_from_its_headers(inputs, tmp_path):
    """2.2 GB of positions in a few MB: refused from the zip and .npy headers, nothing inflated."""
    actor = tmp_path / "bomb.npz"
    _huge_npz(actor, 3_000_000)
    assert actor.stat().st_size < 20 * 2 ** 20
    ran = _child(_generate(inputs, tmp_path, actor=actor, out=tmp_path / "r.npz"), tmp_path)
    _assert_one_line_failure(ran, 2, "bomb.npz declares", "GiB", "input limit")
    assert ran.peak_mb < 600, f"peak {ran.peak_mb:.0f} MB: the archive was inflated"


def test_a_tiny_checkpoint_declaring_the_largest_model_is_refused_before_building_it(inputs, tmp_path):
    def largest(payload):
        payload["config"]["model"].update(d_model=8192, decoder_layers=64, encoder_layers=64, heads=128, ffn=65536)
    ck = _checkpoint(tmp_path, "largest.pt", largest)
    ran = _child(_generate(inputs, tmp_path, "--checkpoint", str(ck)), tmp_path, timeout=300)
    _assert_one_line_failure(ran, 2, "largest.pt", "weights do not fit")
    assert ran.peak_mb < REFUSED_PEAK_MB, f"peak {ran.peak_mb:.0f} MB"


def test_a_checkpoint_archive_declaring_more_than_the_limit_is_refused_unread(inputs, tmp_path, monkeypatch):
    """The .pt's zip directory declares more than the checkpoint limit: refused before torch inflates it."""
    import zipfile

    from model_core import limits, safe_io
    ck = tmp_path / "padded.pt"
    ck.write_bytes(STARTER.read_bytes())
    with zipfile.ZipFile(ck, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        with archive.open("remos_cmu_starter/padding", "w", force_zip64=True) as member:
            for _ in range(64):
                member.write(bytes(2 ** 20))
    monkeypatch.setattr(safe_io, "DEFAULT_LIMITS", limits.Limits(max_checkpoint_mb=32), raising=False)
    monkeypatch.setattr(limits, "DEFAULT_LIMITS", limits.Limits(max_checkpoint_mb=32))
    with pytest.raises(safe_io.WeightsFileError) as info:
        safe_io.load_weights_only(ck)
    assert info.value.kind == "too_large" and "declares" in info.value.detail


@pytest.mark.parametrize("value", ["100000", "1000000000"])
def test_threads_past_the_cores_are_refused_in_one_line(value, inputs, tmp_path):
    ran = _child(_generate(inputs, tmp_path, "--threads", value), tmp_path)
    _assert_one_line_failure(ran, 2, "threads must be a whole number from 0")
    assert ran.peak_mb < REFUSED_PEAK_MB


def test_a_bvh_with_a_utf8_bom_is_read(inputs, tmp_path, capsys):
    actor = tmp_path / "bom.bvh"
    actor.write_bytes(b"\xef\xbb\xbf" + inputs["bvh"].read_bytes())
    ran = _in_process(_generate(inputs, tmp_path, actor=actor), capsys)
    assert ran.code == 0, ran.err
    assert read_bvh(tmp_path / "reactor.bvh").num_frames == 40
