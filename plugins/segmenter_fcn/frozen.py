"""Outputs of a frozen encoder front, computed once per cell and variant and reused.

With ``freeze`` set, the stages up to the freeze boundary never change
during a fit, and between fits only if the frozen weights do (a fresh fit
without ``pretrained`` draws a new random encoder). So their output for a
training cell is a function of three things: the cell's network input (after
normalisation and padding), the dihedral symmetry augmentation applied to it,
and the frozen weights. ``FrozenFeatures`` keeps these outputs keyed by

* a BLAKE2b hash of the cell's normalised, padded input bytes (so the key
  does not depend on the cell's index in the pool, which a new mission may
  change, and a change of band statistics is a new key);
* the symmetry code (0 is the identity, the only one used without
  ``augment``; with it, each of the 8 symmetries of a square cell, or 4 of a
  rectangular one, that a training step draws gets its own entry: a 3x3
  convolution is not rotation-equivariant, so rotating the features of the
  unrotated cell would not be the same);

and drops every entry when the fingerprint of the frozen weights (a hash of
their bytes, the boundary and the device) changes.

Every entry is computed on its own, one cell at a time, whether it is then
stored or not, so a fit gives bit for bit the same weights with the cache
on, off (``feature_cache_mb: 0``) or full, in whatever order entries were
filled. Entries stop being added once ``limit_bytes`` is reached (nothing
is evicted).
"""

from __future__ import annotations

import hashlib

import torch

from novelmap_segmenter_fcn.network import FCN8s
from novelmap_segmenter_fcn.training import apply_symmetry, to_device


def input_key(x: torch.Tensor) -> bytes:
    """Hash of one cell's network input ``(C, H, W)`` (a CPU tensor)."""
    data = x.detach().contiguous().numpy().tobytes()
    return hashlib.blake2b(data, digest_size=16).digest()


def weights_fingerprint(net: FCN8s, boundary: str, device: torch.device) -> str:
    """Hash of every parameter and buffer of the frozen stages, the boundary and the device."""
    digest = hashlib.blake2b(digest_size=16)
    digest.update(f"{boundary}|{device}".encode())
    for module in net.frozen_modules(boundary):
        for name, value in module.state_dict().items():
            digest.update(name.encode())
            digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


class FrozenFeatures:
    """The cache of the module docstring; ``hits``/``misses`` count look-ups since ``reset_counts``."""

    def __init__(self) -> None:
        self.fingerprint: str | None = None
        self.entries: dict[tuple[bytes, int], dict[str, torch.Tensor]] = {}
        self.nbytes = 0
        self.hits = 0
        self.misses = 0

    def prepare(self, fingerprint: str) -> None:
        """Start a fit: keep the entries if the frozen weights are the same, else drop them."""
        if fingerprint != self.fingerprint:
            self.entries.clear()
            self.nbytes = 0
            self.fingerprint = fingerprint
        self.hits = self.misses = 0

    def batch(
        self,
        net: FCN8s,
        boundary: str,
        x: torch.Tensor,
        indices,
        codes: list[int],
        keys: list[bytes],
        device: torch.device,
        limit_bytes: int,
    ) -> dict[str, torch.Tensor]:
        """The frozen front's outputs for cells ``indices`` of ``x`` (CPU ``(N, C, H, W)``)
        under symmetries ``codes``, concatenated into a batch on ``device``."""
        square = x.shape[-1] == x.shape[-2]
        parts: list[dict[str, torch.Tensor]] = []
        for index, code in zip(indices, codes, strict=True):
            key = (keys[index], int(code))
            found = self.entries.get(key)
            if found is None:
                self.misses += 1
                found = self._compute(net, boundary, x[index], code, square, device)
                size = sum(t.numel() * t.element_size() for t in found.values())
                if self.nbytes + size <= limit_bytes:
                    self.entries[key] = found
                    self.nbytes += size
            else:
                self.hits += 1
            parts.append(found)
        return {name: torch.cat([p[name] for p in parts]) for name in parts[0]}

    @staticmethod
    def _compute(
        net: FCN8s,
        boundary: str,
        xi: torch.Tensor,
        code: int,
        square: bool,
        device: torch.device,
    ) -> dict[str, torch.Tensor]:
        # Ordinary tensors even when called under inference mode (the validation
        # loss), so that a training step may use them later; no autograd graph.
        with torch.inference_mode(False), torch.no_grad():
            t = to_device(apply_symmetry(xi, code, square).unsqueeze(0), device)
            out = net.forward_front(t, boundary)
        return out
