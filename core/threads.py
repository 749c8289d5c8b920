"""Thread counts, the one place that sets them, and the CPU the numbers came from.

A library call (``novelmap.run``), a matrix run in the driver's process and a
segmenter's fit each want their own count, and the caller's must come back
afterwards; so nothing sets torch's count except through :func:`torch_threads`,
apart from ``novelmap serve``, which sets it once for its own process's
lifetime.

The same config, seed and thread count give the same numbers on the same CPU;
another CPU's vector kernels (AVX2, AVX-512, NEON) round float32 sums in
another order, and over missions of training that shows. :func:`compute_platform`
is what ``run.json`` records of it, so a reproduction can say when it ran on
other kernels.
"""

from __future__ import annotations

import contextlib
import os
import platform
from collections.abc import Iterator
from typing import Any

#: The variables the native thread pools (OpenMP, MKL, OpenBLAS) read when they load;
#: matrix workers start with them set to their share of the cores.
THREAD_ENV: tuple[str, ...] = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """torch uses ``threads`` threads inside the block and the caller's count after it;
    ``None`` (or 0) leaves the count alone."""
    if not threads:
        yield
        return
    import torch

    saved = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(saved)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "Hardware"):
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def compute_platform() -> dict[str, Any]:
    """What the run computes on: torch's CPU kernel set (``torch.backends.cpu.
    get_cpu_capability()``, e.g. ``AVX2``; ``ATEN_CPU_CAPABILITY`` overrides it),
    the machine, the CPU model and torch's version."""
    import torch

    return {
        "capability": torch.backends.cpu.get_cpu_capability(),
        "machine": platform.machine(),
        "model": _cpu_model(),
        "torch": torch.__version__,
        "aten_cpu_capability_env": os.environ.get("ATEN_CPU_CAPABILITY"),
    }
