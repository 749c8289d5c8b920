"""Which torch device a component runs on: the one place that decides.

``resolve_device(name)`` turns a plugin's ``device`` parameter into a
``torch.device``:

``auto``
    CUDA if ``torch.cuda.is_available()``, else Apple's MPS if
    ``torch.backends.mps.is_available()``, else the CPU.
``cpu``, ``cuda``, ``mps``
    exactly that device; one that this machine (or this torch build) does not
    have is a one-line ``UserError``, never a silent fallback to the CPU.

Arrays handed between components stay numpy on the CPU: a plugin that runs on
another device moves its inputs there and its outputs back.
"""

from __future__ import annotations

import torch

from novelmap.errors import UserError

#: The names a ``device`` parameter accepts.
DEVICE_NAMES: tuple[str, ...] = ("auto", "cpu", "cuda", "mps")


def cuda_available() -> bool:
    return bool(torch.cuda.is_available())


def mps_available() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return bool(mps is not None and mps.is_available())


def _why_not(name: str) -> str:
    if name == "cuda":
        if torch.version.cuda is None:
            return f"this torch {torch.__version__} is built without CUDA"
        return "torch finds no CUDA GPU on this machine"
    mps = getattr(torch.backends, "mps", None)
    if mps is None or not mps.is_built():
        return f"this torch {torch.__version__} is built without MPS"
    return "torch finds no MPS device on this machine"


def resolve_device(name: str, where: str = "device") -> torch.device:
    """``torch.device`` for ``name`` (one of ``DEVICE_NAMES``); ``where`` starts error lines.

    ``auto`` prefers CUDA, then MPS, then the CPU. An explicit device that is
    not available is a ``UserError`` of one line naming it and why.
    """
    if name not in DEVICE_NAMES:
        raise UserError(
            f"{where}: unknown device {name!r}; expected one of {', '.join(DEVICE_NAMES)}"
        )
    if name == "auto":
        if cuda_available():
            return torch.device("cuda")
        if mps_available():
            return torch.device("mps")
        return torch.device("cpu")
    if name == "cuda" and not cuda_available():
        raise UserError(
            f"{where}: device 'cuda' is not available ({_why_not('cuda')}); use 'cpu' or 'auto'"
        )
    if name == "mps" and not mps_available():
        raise UserError(
            f"{where}: device 'mps' is not available ({_why_not('mps')}); use 'cpu' or 'auto'"
        )
    return torch.device(name)
