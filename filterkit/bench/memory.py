"""Peak memory of a piece of work: allocated CUDA memory on a GPU, the process's peak resident set on the CPU.

On the CPU the peak resident set (``VmHWM``) is reset through ``/proc/self/clear_refs`` (Linux 4.0 and later), so
the figure is the process's high-water mark during the work, weights and the Python runtime included; the increase
over the resident set before the work is reported beside it. Memory freed by earlier work is first handed back to
the system (``malloc_trim``, glibc), so that it is not silently reused and the increase is the work's own.
"""

from __future__ import annotations

import ctypes
import gc
from collections.abc import Callable
from pathlib import Path

import torch

MIB = 2**20


def _status_kib(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _release_freed_memory() -> None:
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def _reset_cpu_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def peak_memory(work: Callable[[], None], device: torch.device) -> dict[str, float | None]:
    """Runs ``work`` once and reports the memory it took.

    Args:
        work: the work (its result is discarded).
        device: where it runs.

    Returns:
        ``{"peak_mib", "increase_mib"}``: on CUDA the peak of ``torch.cuda.max_memory_allocated`` and its increase
        over the memory allocated before; on the CPU the peak resident set and its increase over the resident set
        before. None where the platform does not tell (no ``/proc``).
    """
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        before = torch.cuda.memory_allocated(device)
        work()
        torch.cuda.synchronize(device)
        peak = torch.cuda.max_memory_allocated(device)
        return {"peak_mib": peak / MIB, "increase_mib": (peak - before) / MIB}
    _release_freed_memory()
    before = _status_kib("VmRSS")
    if before is None or not _reset_cpu_peak():
        work()
        return {"peak_mib": None, "increase_mib": None}
    work()
    peak = _status_kib("VmHWM")
    return {"peak_mib": peak / 1024, "increase_mib": (peak - before) / 1024}
