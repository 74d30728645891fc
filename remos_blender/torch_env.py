"""Is PyTorch importable inside Blender, which version, which devices (never imported at register)."""
from __future__ import annotations

import importlib
import os
import sys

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
    from ._core import core_module
    return core_module("threads").default_threads()


def set_cpu_threads(requested: int = 0) -> int:
    """Apply a torch intra-op thread count (0: the default above); returns the previous count."""
    from ._core import core_module
    return core_module("threads").set_threads(max(0, requested))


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
