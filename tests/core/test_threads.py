import os

import pytest
import torch

from model_core.cli import generate
from model_core.threads import default_threads, max_threads, physical_cores, set_threads


def test_default_leaves_a_physical_core_free():
    cores = physical_cores()
    assert 1 <= cores <= (os.cpu_count() or cores)
    assert default_threads() == max(1, min(8, cores - 1))


def test_set_threads_applies_and_returns_the_previous_count():
    before = torch.get_num_threads()
    try:
        assert set_threads(1) == before and torch.get_num_threads() == 1
        assert set_threads(0) == 1 and torch.get_num_threads() == default_threads()
        with pytest.raises(ValueError, match="from 0"):
            set_threads(-2)
    finally:
        torch.set_num_threads(before)


def _threads_flag(n: int) -> list[str]:
    known = generate.parser()._option_string_actions
    return ["--threads", str(n)] if "--threads" in known else ["--set", f"threads={n}"]


def test_cli_refuses_negative_threads_and_keeps_the_callers_count(capsys, tmp_path):
    before = torch.get_num_threads()
    assert generate.main(["--actor", "x.bvh", "--out", str(tmp_path / "o.npz"), *_threads_flag(-1)]) == 2
    assert "threads" in capsys.readouterr().err
    assert generate.main(["--actor", str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "o.npz"),
                          *_threads_flag(1)]) == 2           # fails on the file, after setting threads
    assert torch.get_num_threads() == before


def test_more_threads_than_cores_are_refused_before_torch_is_touched(capsys, tmp_path):
    """A count past the machine's cores (100000 made torch segfault and starved other processes)."""
    before = torch.get_num_threads()
    most = max_threads()
    assert most >= max(1, physical_cores())
    for n in (most + 1, 100_000):
        with pytest.raises(ValueError, match=f"from 0 \\(automatic\\) to {most}"):
            set_threads(n)
        assert torch.get_num_threads() == before
    assert set_threads(most) == before          # the machine's own count is fine
    try:
        assert set_threads(before) == most      # and a count this process had is always allowed back
    finally:
        torch.set_num_threads(before)
    code = generate.main(["--actor", "x.bvh", "--out", str(tmp_path / "o.npz"), *_threads_flag(100_000)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "threads must be" in err and "Traceback" not in err, err
    assert torch.get_num_threads() == before
