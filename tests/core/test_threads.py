import os

import pytest
import torch

from model_core import generate
from model_core.threads import default_threads, physical_cores, set_threads


def test_default_leaves_a_physical_core_free():
    cores = physical_cores()
    assert 1 <= cores <= (os.cpu_count() or cores)
    assert default_threads() == max(1, min(8, cores - 1))


def test_set_threads_applies_and_returns_the_previous_count():
    before = torch.get_num_threads()
    try:
        assert set_threads(1) == before and torch.get_num_threads() == 1
        assert set_threads(0) == 1 and torch.get_num_threads() == default_threads()
        with pytest.raises(ValueError, match="positive"):
            set_threads(-2)
    finally:
        torch.set_num_threads(before)


def test_cli_refuses_negative_threads_and_keeps_the_callers_count(capsys, tmp_path):
    before = torch.get_num_threads()
    assert generate.main(["--actor", "x.bvh", "--out", str(tmp_path / "o.npz"), "--threads", "-1"]) == 2
    assert "--threads" in capsys.readouterr().err
    assert generate.main(["--actor", str(tmp_path / "missing.bvh"), "--out", str(tmp_path / "o.npz"),
                          "--threads", "1"]) == 2           # fails on the file, after setting threads
    assert torch.get_num_threads() == before
