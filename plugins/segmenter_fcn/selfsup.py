"""Self-supervised pretraining of the FCN's encoder on unlabelled imagery (issue 14).

Objectives (``pretrain_objective``):

* ``contrastive``: SimCLR. Two views of each image, each a random dihedral
  symmetry (``training.apply_symmetry``) and a colour change in normalised
  units (contrast factor in [0.6, 1.4], brightness shift in [-0.4, 0.4], a
  per-band shift in [-0.2, 0.2]); conv5_3's activations averaged over space,
  a two-layer projection head, and the NT-Xent loss with
  ``pretrain_temperature`` between the 2B views of a batch.
* ``masked``: masked-patch reconstruction. A random symmetry, then a share
  ``pretrain_mask_ratio`` of ``pretrain_mask_patch`` px patches set to 0 (the
  band mean); a light decoder (3x3 conv, ReLU, 1x1 conv to ``C * 16**2``
  channels, pixel shuffle) reconstructs the normalised pixels from conv5_3
  (stride 16); the loss is the mean squared error over the hidden pixels.

The projection head and the decoder are discarded; only the encoder's
tensors (``stages.*``: the 13 convolutions and their batch norm) are kept.
Every random draw (initialisation, batches, views, masks) comes from one
``torch.Generator`` seeded with the seed, so a seed gives the same weights.

Cache: the result is one ``torch.save`` file per key in ``pretrain_cache_dir``
(``<sha256>.pt``, written to a temporary file there and renamed), read back
with ``weights_only=True``; the key hashes the images' bytes and shape, the
objective's parameters, the network's shape, the seed, the device type and the
torch thread count (sums reduce in another order on another count, so weights
computed on 2 threads must not serve a 1-thread run). A file that does not
read back as one is treated as a miss and rewritten.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from novelmap.api import UserError
from novelmap_segmenter_fcn.network import LAYER_STRIDES, FCN8s
from novelmap_segmenter_fcn.training import apply_symmetry, draw_symmetries, to_device

CACHE_FORMAT = "novelmap.segmenter.fcn.pretrain"
CACHE_VERSION = 2
#: The layer both objectives read; the deepest convolution before pool5.
FEATURE_LAYER = "conv5_3"
#: Parameters of ``FCNParams`` that change what pretraining learns (the cache key).
OBJECTIVE_PARAMS = (
    "pretrain_objective",
    "pretrain_steps",
    "pretrain_batch_size",
    "pretrain_lr",
    "pretrain_temperature",
    "pretrain_mask_ratio",
    "pretrain_mask_patch",
)


def encoder_state(net: FCN8s) -> dict[str, torch.Tensor]:
    """The encoder's tensors (``stages.*``) as CPU clones, keyed like ``net.state_dict()``."""
    return {
        k: v.detach().cpu().clone() for k, v in net.state_dict().items() if k.startswith("stages.")
    }


def _init(module: nn.Module, generator: torch.Generator) -> nn.Module:
    """Kaiming-normal weights and zero biases from ``generator`` (never torch's global one)."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu", generator=generator)
                if m.bias is not None:
                    m.bias.zero_()
    return module


def projection_head(channels: int, generator: torch.Generator) -> nn.Module:
    return _init(
        nn.Sequential(
            nn.Linear(channels, channels), nn.ReLU(), nn.Linear(channels, max(8, channels // 2))
        ),
        generator,
    )


def reconstruction_decoder(channels: int, bands: int, generator: torch.Generator) -> nn.Module:
    stride = LAYER_STRIDES[FEATURE_LAYER]
    return _init(
        nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, bands * stride * stride, 1),
            nn.PixelShuffle(stride),
        ),
        generator,
    )


def nt_xent(z1: torch.Tensor, z2: torch.Tensor, temperature: float) -> torch.Tensor:
    """SimCLR's loss: each view's positive is the other view of its image, the
    other 2B - 2 views are its negatives."""
    z = F.normalize(torch.cat([z1, z2]), dim=1)
    sim = z @ z.T / temperature
    n = len(z1)
    sim = sim.masked_fill(torch.eye(2 * n, dtype=torch.bool, device=sim.device), float("-inf"))
    targets = torch.cat([torch.arange(n, 2 * n), torch.arange(n)]).to(sim.device)
    return F.cross_entropy(sim, targets)


def _symmetric(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    square = x.shape[-1] == x.shape[-2]
    codes = draw_symmetries(x, generator)
    return torch.stack([apply_symmetry(t, c, square) for t, c in zip(x, codes, strict=True)])


def contrastive_view(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One augmented view of normalised ``(B, C, H, W)``: symmetry, contrast, brightness, colour."""
    b, c = x.shape[:2]
    v = _symmetric(x, generator)
    contrast = 0.6 + 0.8 * torch.rand((b, 1, 1, 1), generator=generator)
    brightness = 0.8 * torch.rand((b, 1, 1, 1), generator=generator) - 0.4
    colour = 0.4 * torch.rand((b, c, 1, 1), generator=generator) - 0.2
    return v * contrast + brightness + colour


def patch_mask(
    x: torch.Tensor, ratio: float, patch: int, generator: torch.Generator
) -> torch.Tensor:
    """``(B, 1, H, W)`` float mask, 1 on hidden patches (at least one per image)."""
    b, _, h, w = x.shape
    gh, gw = -(-h // patch), -(-w // patch)
    hidden = torch.rand((b, 1, gh, gw), generator=generator) < ratio
    none = ~hidden.flatten(1).any(dim=1)
    hidden[none, :, 0, 0] = True  # every image has something to reconstruct
    full = hidden.repeat_interleave(patch, dim=2).repeat_interleave(patch, dim=3)
    return full[:, :, :h, :w].float()


def pretrain_encoder(
    net: FCN8s,
    x: torch.Tensor,
    *,
    params: dict,
    generator: torch.Generator,
    device: torch.device,
) -> list[float]:
    """Train ``net``'s encoder on normalised, padded ``x`` ``(N, C, H, W)`` with the
    objective of ``params`` (``FCNParams`` values); returns the loss of every step."""
    objective = params["pretrain_objective"]
    if objective not in ("contrastive", "masked"):
        raise UserError(
            f"FCNSegmenter: pretrain_objective must be contrastive or masked, got {objective!r}"
        )
    n = len(x)
    if objective == "contrastive" and n < 2:
        raise UserError("FCNSegmenter.pretrain: contrastive pretraining needs at least 2 images")
    channels = net.stages[FEATURE_LAYER].conv.out_channels
    if objective == "contrastive":
        aux = projection_head(channels, generator)
    else:
        aux = reconstruction_decoder(channels, x.shape[1], generator)
    aux.to(device)
    encoder = net.stages
    optimizer = torch.optim.Adam(
        [*encoder.parameters(), *aux.parameters()], lr=params["pretrain_lr"]
    )
    batch = min(params["pretrain_batch_size"], n)
    losses: list[float] = []
    order = torch.randperm(n, generator=generator)
    pos = 0
    net.train()
    try:
        for _ in range(params["pretrain_steps"]):
            if pos + batch > n:  # a new epoch: a fresh permutation, full batches only
                order, pos = torch.randperm(n, generator=generator), 0
            xb = x[order[pos : pos + batch]]
            pos += batch
            if objective == "contrastive":
                v1 = contrastive_view(xb, generator)
                v2 = contrastive_view(xb, generator)
                f1 = net.encode(to_device(v1, device), FEATURE_LAYER).mean(dim=(2, 3))
                f2 = net.encode(to_device(v2, device), FEATURE_LAYER).mean(dim=(2, 3))
                loss = nt_xent(aux(f1), aux(f2), params["pretrain_temperature"])
            else:
                target = _symmetric(xb, generator)
                mask = patch_mask(
                    target, params["pretrain_mask_ratio"], params["pretrain_mask_patch"], generator
                )
                target, mask = to_device(target, device), to_device(mask, device)
                recon = aux(net.encode(target * (1 - mask), FEATURE_LAYER))
                err = (recon - target) ** 2 * mask
                loss = err.sum() / (mask.sum() * target.shape[1])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
    finally:
        net.eval()
    return losses


# -- the cache --------------------------------------------------------------------
def cache_key(
    images: np.ndarray, params: dict, architecture: dict, seed: int, device: str, threads: int
) -> str:
    """sha256 over the images (bytes and shape) and everything that changes the result,
    the torch thread count included (sums reduce in another order on another count)."""
    h = hashlib.sha256()
    arr = np.ascontiguousarray(images, dtype=np.float32)
    h.update(json.dumps(list(arr.shape)).encode())
    h.update(memoryview(arr).cast("B"))
    meta = {
        "format": CACHE_FORMAT,
        "version": CACHE_VERSION,
        "params": {k: params[k] for k in OBJECTIVE_PARAMS},
        "architecture": architecture,
        "seed": int(seed),
        "device": device,
        "threads": int(threads),
        "torch": torch.__version__,
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()


def cache_path(cache_dir: str, key: str) -> Path:
    # The key is hex: the file cannot land outside the directory.
    return Path(os.path.expanduser(cache_dir)) / f"{key}.pt"


def read_cached(path: Path) -> dict | None:
    """A cache file's payload, or ``None`` when absent or not one ``write_cached`` wrote."""
    if not path.is_file():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # damaged or foreign: recompute and overwrite
        return None
    ok = (
        isinstance(payload, dict)
        and payload.get("format") == CACHE_FORMAT
        and payload.get("version") == CACHE_VERSION
        and isinstance(payload.get("encoder"), dict)
        and all(isinstance(v, torch.Tensor) for v in payload["encoder"].values())
        and isinstance(payload.get("band_mean"), torch.Tensor)
        and isinstance(payload.get("band_std"), torch.Tensor)
        and isinstance(payload.get("loss"), list)
    )
    return payload if ok else None


def write_cached(path: Path, payload: dict) -> None:
    """``torch.save`` to a temporary file beside ``path``, then an atomic rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".pretrain-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": CACHE_FORMAT, "version": CACHE_VERSION, **payload}, f)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# -- a raster file as the source ------------------------------------------------------
def read_tiles(path: str, tile: int) -> np.ndarray:
    """An 8- or 16-bit image file OpenCV reads (PNG, JPEG, TIFF), scaled by its dtype to
    [0, 1], bands in file order (RGB, not OpenCV's BGR), cut into ``(N, tile, tile, C)``
    tiles, the remainder at the border dropped. Read here, not through the worlds'
    readers: plugins do not import each other."""
    import cv2

    where = "fcn pretrain_source"
    data = cv2.imread(os.path.expanduser(path), cv2.IMREAD_UNCHANGED)
    if data is None or data.dtype not in (np.uint8, np.uint16):
        raise UserError(f"{where}: {path} is not an 8- or 16-bit image file OpenCV can read")
    if data.ndim == 2:
        data = data[..., None]
    elif data.shape[2] in (3, 4):
        data = data[..., [2, 1, 0, *range(3, data.shape[2])]]  # BGR(A) -> RGB(A)
    image = data.astype(np.float32) / np.iinfo(data.dtype).max
    rows, cols = image.shape[0] // tile, image.shape[1] // tile
    if rows < 1 or cols < 1:
        raise UserError(
            f"{where}: {path} is {image.shape[1]} x {image.shape[0]} px, smaller than one "
            f"pretrain_tile of {tile} px"
        )
    cut = image[: rows * tile, : cols * tile]
    return np.ascontiguousarray(
        cut.reshape(rows, tile, cols, tile, -1)
        .transpose(0, 2, 1, 3, 4)
        .reshape(-1, tile, tile, image.shape[2])
    )
