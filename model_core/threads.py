"""How many CPU threads torch should use: one default for the CLI and the Blender add-on.

torch's own default (every core) collapses when the machine is busy: OpenMP workers spin
waiting for a core another process holds (measured 9x slower on a loaded 2-core machine, where
one thread was faster). Leaving one physical core free avoids that at little cost when idle.
"""
from __future__ import annotations

import os
from pathlib import Path

MAX_DEFAULT_THREADS = 8   # beyond this the model's small matrices stop scaling


def _usable_cpus() -> set[int] | None:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def physical_cores() -> int:
    """Physical cores this process may run on (SMT siblings counted once; >= 1)."""
    cpus = _usable_cpus()
    cores = set()
    for cpu in sorted(cpus) if cpus is not None else []:
        topo = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            cores.add((topo.joinpath("physical_package_id").read_text().strip(),
                       topo.joinpath("core_id").read_text().strip()))
        except OSError:
            cores = set()
            break
    if cores:
        return len(cores)
    return max(1, len(cpus) if cpus else (os.cpu_count() or 1))


def default_threads() -> int:
    """Torch CPU threads when the user sets none: the physical cores but one (1 to 8)."""
    return max(1, min(MAX_DEFAULT_THREADS, physical_cores() - 1))


def max_threads() -> int:
    """The most CPU threads a run may ask for: the CPUs this process may run on (>= 1)."""
    cpus = _usable_cpus()
    return max(1, len(cpus) if cpus else (os.cpu_count() or 1), physical_cores())


def check_threads(requested) -> int:
    """A requested thread count as an int: 0 (automatic) to `max_threads()`; ValueError otherwise."""
    most = max_threads()
    if isinstance(requested, bool) or not isinstance(requested, int) or not 0 <= requested <= most:
        raise ValueError(f"threads must be a whole number from 0 (automatic) to {most} (the CPU cores this "
                         f"machine gives the process), got {requested!r}")
    return requested


_held_before: set[int] = set()   # counts this process had before a set_threads: always allowed back


def set_threads(requested: int = 0) -> int:
    """Apply a torch intra-op thread count (0: `default_threads()`, at most `max_threads()`, checked
    before torch is touched); returns the previous count, which may always be set back."""
    import torch
    previous = torch.get_num_threads()
    if requested not in _held_before:
        check_threads(requested)
    _held_before.add(previous)
    n = requested or default_threads()
    if previous != n:
        torch.set_num_threads(n)
    return previous
