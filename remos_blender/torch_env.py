"""Is PyTorch importable inside Blender, which version, which devices (never imported at register)."""
from __future__ import annotations

import importlib
import os
import sys

from model_core import threads   # torch-free: it imports torch only when a count is set

INSTALL_HINT = ("open Edit > Preferences > Add-ons > ReMoS and click Install PyTorch, "
                "or point 'Existing site-packages' to a folder that contains torch")

_status: tuple[bool, str, list[str], str] | None = None


def torch_status(refresh: bool = False) -> tuple[bool, str, list[str], str]:
    """(ok, version, devices, reason): whether `import torch` works here; cached until refresh."""
    global _status
    if _status is not None and not refresh:
        return _status
    try:
        torch = importlib.import_module("torch")
    except Exception as exc:  # ImportError, or a broken install raising anything else
        _status = (False, "", [], f"PyTorch cannot be imported in Blender's Python "
                                  f"({type(exc).__name__}: {exc}); {INSTALL_HINT}")
        return _status
    _status = (True, str(getattr(torch, "__version__", "?")), available_devices(torch), "")
    return _status


def available_devices(torch) -> list[str]:
    """Devices this torch build can use, 'cpu' first."""
    devices = ["cpu"]
    try:
        if torch.cuda.is_available():
            devices += [f"cuda:{i} ({torch.cuda.get_device_name(i)})"
                        for i in range(torch.cuda.device_count())]
    except (RuntimeError, AssertionError):  # a CUDA build without a usable driver
        pass
    try:
        if torch.backends.mps.is_available():
            devices.append("mps")
    except (AttributeError, RuntimeError):  # builds without the MPS backend
        pass
    return devices


def default_cpu_threads() -> int:
    """Torch CPU threads when the user sets none: physical cores but one (model_core.threads)."""
    return threads.default_threads()


_holders = 0                 # generations that hold torch's thread count now
_count_before: int | None = None   # torch's count before the first of them took it


def set_cpu_threads(requested: int = 0) -> int:
    """Apply a torch intra-op thread count for one generation (0: the default above; more than the
    machine's CPUs: all of them); returns the previous count. Give it back with
    `restore_cpu_threads`: when overlapping generations end, in any order, torch has the count it
    had before the first began."""
    global _holders, _count_before
    requested = min(max(0, int(requested)), threads.max_threads())
    previous = threads.set_threads(requested)
    if _holders == 0:
        _count_before = previous
    _holders += 1
    return previous


def restore_cpu_threads(previous: int) -> None:
    """One generation gives its thread count back; the last one restores the count from before the first."""
    global _holders, _count_before
    import torch
    if _holders <= 0:   # not taken through set_cpu_threads: put back what the caller had
        torch.set_num_threads(previous)
        return
    _holders -= 1
    if _holders == 0:
        torch.set_num_threads(_count_before if _count_before is not None else previous)
        _count_before = None


def add_site_packages(path: str) -> bool:
    """Put an existing site-packages folder on sys.path (once); True when it is there now."""
    if not path:
        return False
    path = os.path.abspath(os.path.expanduser(path))
    if not os.path.isdir(path):
        return False
    if path not in sys.path:
        sys.path.append(path)
        importlib.invalidate_caches()
    return True


def forget() -> None:
    """Drop the cached status (after an install or a sys.path change)."""
    global _status
    _status = None
