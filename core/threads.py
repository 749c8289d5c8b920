"""Thread counts: the one place that sets them.

A library call (``novelmap.run``), a matrix run in the driver's process and a
segmenter's fit each want their own count, and the caller's must come back
afterwards; so nothing sets torch's count except through :func:`torch_threads`,
apart from ``novelmap serve``, which sets it once for its own process's
lifetime.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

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
