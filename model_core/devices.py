"""The one device resolver: a device name (any case) -> torch.device, or a clear error."""
from __future__ import annotations

import torch

DEVICES = ("auto", "cpu", "cuda", "mps")


def _mps_available() -> bool:
    return bool(getattr(torch.backends, "mps", None) and torch.backends.mps.is_available())


def resolve_device(device: str) -> torch.device:
    """'auto' picks CUDA, then MPS, then CPU; an unavailable explicit device is a ValueError."""
    name = str(device).lower()
    if name not in DEVICES:
        raise ValueError(f"unknown device {device!r}; use auto, cpu, cuda or mps")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "mps" if _mps_available() else "cpu")
    if (name == "cuda" and not torch.cuda.is_available()) or (name == "mps" and not _mps_available()):
        seen = "no CUDA GPU" if name == "cuda" else "no MPS backend"
        raise ValueError(f"device {name.upper()} is not available (torch sees {seen}); choose Auto or CPU")
    return torch.device(name)


def native_bfloat16(device: torch.device) -> bool:
    """Whether bfloat16 math runs in hardware here (else autocast to it is several times slower)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return True
    try:   # oneDNN's own check (AVX-512 BF16 or AMX); private, so fall back to the ISA name
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return "AVX512" in torch.backends.cpu.get_cpu_capability()
