"""Pieces of the training loop that do not depend on the network: input checks,
per-band normalisation, padding to the network's stride, augmentation, class
weights, the validation split and the torch runtime settings."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F
import torch.utils.deterministic

from novelmap.api import UserError, torch_threads

#: A band whose standard deviation is below this is treated as constant
#: (divided by 1) instead of being blown up by a near-zero denominator.
MIN_BAND_STD = 1e-6


def check_images(images: np.ndarray, where: str, bands: int | None = None) -> np.ndarray:
    """``images`` as float32 ``(N, H, W, C)``; ``UserError`` on anything else."""
    arr = np.asarray(images)
    if arr.ndim != 4:
        raise UserError(
            f"{where}: expected images of shape (N, H, W, C), got an array of shape {arr.shape}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise UserError(f"{where}: expected at least one non-empty image, got shape {arr.shape}")
    if bands is not None and arr.shape[3] != bands:
        raise UserError(
            f"{where}: the model was trained on {bands} bands, got images with {arr.shape[3]}"
        )
    if not np.issubdtype(arr.dtype, np.floating):
        raise UserError(f"{where}: expected float images scaled to [0, 1], got dtype {arr.dtype}")
    arr = arr.astype(np.float32, copy=False)
    if not np.isfinite(arr).all():
        raise UserError(f"{where}: images hold NaN or infinite values")
    return arr


def check_labels(
    labels: np.ndarray, images: np.ndarray, n_classes: int, ignore_index: int, where: str
) -> np.ndarray:
    """``labels`` as int64 ``(N, H, W)`` matching ``images``, ids in ``0..K-1`` or the ignore index."""
    arr = np.asarray(labels)
    if arr.shape != images.shape[:3]:
        raise UserError(
            f"{where}: expected labels of shape {images.shape[:3]} to match the images, "
            f"got {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        raise UserError(f"{where}: expected integer class ids, got labels of dtype {arr.dtype}")
    if n_classes < 2:
        raise UserError(f"{where}: expected n_classes >= 2, got {n_classes}")
    arr = arr.astype(np.int64, copy=False)
    bad = (arr != ignore_index) & ((arr < 0) | (arr >= n_classes))
    if bad.any():
        found = np.unique(arr[bad])[:5].tolist()
        raise UserError(
            f"{where}: expected class ids in 0..{n_classes - 1} or the ignore index "
            f"{ignore_index}, found {found}"
        )
    return arr


def band_statistics(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-band mean and standard deviation over every pixel of ``images`` (float64 sums)."""
    flat = images.reshape(-1, images.shape[-1]).astype(np.float64)
    mean = flat.mean(axis=0)
    std = flat.std(axis=0)
    std = np.where(std < MIN_BAND_STD, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


def to_network_input(images: np.ndarray, mean: np.ndarray, std: np.ndarray) -> torch.Tensor:
    """Normalised NCHW float32 tensor from ``(N, H, W, C)`` images."""
    x = (images - mean) / std
    return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32))


def to_device(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``x`` on ``device``; images (4-D) channels last, which the convolutions
    run on much faster on CPU (BENCHMARKS.md, segmenter)."""
    if x.dim() == 4:
        return x.to(device, memory_format=torch.channels_last)
    return x.to(device)


def padding_for(size: int, multiple: int) -> int:
    return -size % multiple


def pad_to_multiple(x: torch.Tensor, multiple: int) -> torch.Tensor:
    """Pad ``(N, C, H, W)`` at the bottom and right to multiples of ``multiple``.

    Edge replication rather than zeros: a zero is the band mean after
    normalisation and would draw a false straight edge into the image.
    """
    pad_h, pad_w = padding_for(x.shape[-2], multiple), padding_for(x.shape[-1], multiple)
    if pad_h == 0 and pad_w == 0:
        return x
    return F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")


def pad_labels(y: torch.Tensor, multiple: int, ignore_index: int) -> torch.Tensor:
    """Pad ``(N, H, W)`` labels like ``pad_to_multiple``, with the ignore index."""
    pad_h, pad_w = padding_for(y.shape[-2], multiple), padding_for(y.shape[-1], multiple)
    if pad_h == 0 and pad_w == 0:
        return y
    return F.pad(y, (0, pad_w, 0, pad_h), value=ignore_index)


def symmetry_count(x: torch.Tensor) -> int:
    """How many symmetries ``augment_batch`` draws from for ``(..., H, W)``: 8 when square, else 4."""
    return 8 if x.shape[-1] == x.shape[-2] else 4


def draw_symmetries(x: torch.Tensor, generator: torch.Generator) -> list[int]:
    """One symmetry code per sample of ``x`` (``augment_batch``'s draw, exactly)."""
    return torch.randint(0, symmetry_count(x), (x.shape[0],), generator=generator).tolist()


def apply_symmetry(t: torch.Tensor, code: int, square: bool) -> torch.Tensor:
    """Symmetry ``code`` of ``augment_batch`` applied to one ``(..., H, W)`` tensor.

    Square: ``code % 4`` quarter turns, then a mirror if ``code >= 4``; code 0
    is the identity. Otherwise: identity, flip W, flip H, flip both.
    """
    if square:
        quarter_turns, mirror = code % 4, code >= 4
        t = torch.rot90(t, quarter_turns, (-2, -1))
        return t.flip(-1) if mirror else t
    dims = [(), (-1,), (-2,), (-2, -1)][code]
    return t.flip(dims) if dims else t


def augment_batch(
    x: torch.Tensor, y: torch.Tensor, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply one random symmetry of the square to each sample, the same to image and labels.

    Square cells get one of the 8 elements of the dihedral group (4 rotations
    by 90 degrees, each optionally mirrored); non-square ones one of the 4
    that keep the shape (identity, the two flips, rotation by 180 degrees).
    Aerial images have no preferred orientation, so all are equally likely.
    """
    square = x.shape[-1] == x.shape[-2]
    codes = draw_symmetries(x, generator)
    xs, ys = [], []
    for xi, yi, code in zip(x, y, codes, strict=True):
        xs.append(apply_symmetry(xi, code, square))
        ys.append(apply_symmetry(yi, code, square))
    return torch.stack(xs), torch.stack(ys)


#: ``class_weights`` values and the power of the inverse frequency each applies.
CLASS_WEIGHT_POWERS = {"inverse_frequency": 1.0, "sqrt_inverse_frequency": 0.5}


def inverse_frequency_weights(
    labels: np.ndarray, n_classes: int, ignore_index: int, power: float = 1.0
) -> np.ndarray:
    """Class weights ``(total / (n_present * count_c)) ** power`` for the classes
    present, 0 for the others.

    With ``power`` 1 a class that is present contributes as much to the loss as
    any other in total (weighted counts are all ``total / n_present``); with
    0.5 (``sqrt_inverse_frequency``) a rare class gains the square root of
    that, enough to keep it in the loss without flooding the map with it. An
    absent class never occurs as a target, so its weight has no effect and is
    set to 0.
    """
    flat = labels[labels != ignore_index].ravel()
    counts = np.bincount(flat, minlength=n_classes).astype(np.float64)
    present = counts > 0
    weights = np.zeros(n_classes, dtype=np.float64)
    if present.any():
        weights[present] = (counts.sum() / (present.sum() * counts[present])) ** power
    return weights.astype(np.float32)


def cell_class_pixels(labels: np.ndarray, n_classes: int, ignore_index: int) -> np.ndarray:
    """``(N, n_classes)`` pixel counts of each class in each cell of ``labels`` ``(N, H, W)``."""
    n = len(labels)
    flat = labels.reshape(n, -1).astype(np.int64)
    valid = flat != ignore_index
    cell = np.broadcast_to(np.arange(n)[:, None], flat.shape)[valid]
    codes = cell * n_classes + flat[valid]  # one bincount over (cell, class) pairs
    return np.bincount(codes, minlength=n * n_classes).reshape(n, n_classes)


def split_validation(
    n: int, val_fraction: float, generator: torch.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(train, val)``: ``floor(n * val_fraction)`` random cells held out,
    none when that is 0 (then early stopping is off); at least one cell trains."""
    n_val = min(int(n * val_fraction), n - 1)
    order = torch.randperm(n, generator=generator).numpy()
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def split_validation_by_class(
    class_pixels: np.ndarray, val_fraction: float, generator: torch.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`split_validation`, but no class loses more than ``2 * val_fraction``
    of its pool pixels to validation.

    ``class_pixels`` is :func:`cell_class_pixels`' ``(N, K)``. Cells are taken
    in the same random order; one that would push a class it holds past the
    cap is skipped, so validation may end up smaller. A class found in one
    cell, or in two or three of similar size, then always trains: a random
    split held such a class out of a whole fit about one time in ten, and the
    model forgot it (docs/results.md, "Stability"). The cap is twice the share
    because a class present in most cells sits at about ``val_fraction`` by
    chance; at exactly the share the walk would skip too many cells.
    """
    n = len(class_pixels)
    n_val = min(int(n * val_fraction), n - 1)
    order = torch.randperm(n, generator=generator).numpy()
    cap = 2 * val_fraction * class_pixels.sum(axis=0)
    held = np.zeros(class_pixels.shape[1], dtype=np.int64)
    val: list[int] = []
    for i in order:
        if len(val) == n_val:
            break
        if np.all(held + class_pixels[i] <= cap):
            held += class_pixels[i]
            val.append(int(i))
    val_idx = np.sort(np.array(val, dtype=np.int64))
    return np.setdiff1d(np.arange(n), val_idx), val_idx


@contextlib.contextmanager
def torch_runtime(threads: int | None, deterministic: bool = False) -> Iterator[None]:
    """Set torch's thread count (and deterministic algorithms) for a block, then restore them.

    Both are process-wide settings; restoring them keeps a segmenter from
    changing how other components (another estimator, the tests) run.
    Deterministic mode by default also fills every new tensor with NaN to
    expose reads of uninitialised memory, a debugging aid that costs about a
    tenth of a training step here; it is switched off for the block.
    """
    fill = torch.utils.deterministic
    old_det = torch.are_deterministic_algorithms_enabled()
    old_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    old_fill = fill.fill_uninitialized_memory
    with torch_threads(threads):
        if not deterministic:
            yield
            return
        torch.use_deterministic_algorithms(True, warn_only=True)
        fill.fill_uninitialized_memory = False
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(old_det, warn_only=old_warn)
            fill.fill_uninitialized_memory = old_fill
