"""Shared helpers of the benchmark suite: timing, memory, the machine.

Every figure is a median over ``repeats`` timed calls after one untimed
warm-up call (first calls pay for lazy imports, allocator growth and
thread-pool start-up). The machines these run on are shared and noisy, so
each benchmark also times a *baseline* in the same process and reports its
figures as ratios to it: a ratio survives a busy neighbour far better than
an absolute time does.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from typing import Any


def timed(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median, min and max wall time in seconds of ``repeats`` calls of ``fn``."""
    for _ in range(warmup):
        fn()
    return spread([timed_once(fn)[1] for _ in range(max(1, repeats))])


def spread(times: list[float]) -> dict[str, float]:
    """Median, min and max of wall times in seconds, and how many there are."""
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "repeats": len(times),
    }


def timed_once(fn: Callable[[], Any]) -> tuple[Any, float]:
    """``fn()``'s result and its wall time in seconds (for calls too slow to repeat)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def ratio(a: float, b: float) -> float | None:
    """``a / b``, or ``None`` when the baseline is zero or missing."""
    return a / b if b else None


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB.

    Read from ``VmHWM`` in ``/proc/self/status``: it belongs to the process's
    own address space, which ``exec`` replaces. ``ru_maxrss`` survives
    ``exec``, so a subprocess forked from a 7 GB parent would report 7 GB
    before it allocated anything; it is the fallback off Linux.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def current_rss_mb() -> float:
    """Resident set size now, in MiB, from ``/proc/self/statm`` (0 where unavailable)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except OSError:
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def machine() -> dict[str, Any]:
    """What the figures were measured on: cores, CPU model, memory, versions, load."""
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gb = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    mem_gb = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    import numpy
    import torch

    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "memory_gib": mem_gb,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": torch.__version__,
        "loadavg": list(os.getloadavg()),
    }
