"""The fitted MAF's log-density in a few fused torch ops, for scoring.

zuko's ``flow().log_prob(z)`` rebuilds the lazy transforms and distributions
on every call, multiplies each mask into its weight again and splits the
hyper-network output through views and ``torch.distributions`` helpers:
dozens of tiny ops, and on a cell's 64 x 8 inputs their dispatch, not the
arithmetic, is the cost (issue 16). :class:`FrozenMAF` takes the weights
once, after fitting, with each mask applied and each weight transposed, and
the last layer's rows reordered so a slice gives all shifts and a slice all
log-scales. Its log-density is the same computation, reordered only where
float32 rounding allows (tested against zuko's within 1e-5).

Per autoregressive layer, with ``u = x`` on the way from data to noise::

    h = relu(u W1 + b1);  h = relu(h W2 + b2);  [shift | a] = h W3 + b3
    log_scale = a / (1 + |a| / -log(slope))      zuko's MonotonicAffineTransform
    u <- u * exp(log_scale) + shift

    log p(x) = sum of log_scale over layers and features + log N(u; 0, I)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import zuko
from zuko.distributions import DiagNormal
from zuko.flows.autoregressive import MaskedAutoregressiveTransform
from zuko.nn import MaskedLinear
from zuko.transforms import MonotonicAffineTransform

#: zuko's default minimum slope of MonotonicAffineTransform, which bounds the log-scale.
SLOPE = 1e-3


Pair = tuple[torch.Tensor, torch.Tensor]  # (weight^T with the mask applied, bias)


@dataclass(frozen=True)
class FrozenLayer:
    """One autoregressive layer: its hidden MLP layers, then the (shift | a) output layer."""

    hidden: tuple[Pair, ...]
    out: Pair


@dataclass(frozen=True)
class FrozenMAF:
    """Inference-only copy of a fitted affine MAF; build it with :meth:`from_flow`."""

    dim: int
    layers: tuple[FrozenLayer, ...]

    @classmethod
    def from_flow(cls, flow: zuko.flows.MAF) -> FrozenMAF | None:
        """Freeze ``flow``'s current weights; None where its structure is not the one above.

        None (the caller then keeps zuko's path) guards against a MAF built
        with other options (context, residual blocks, splines) or a zuko
        whose internals moved.
        """
        transforms = getattr(flow.transform, "transforms", None)
        base = flow.base()
        if not transforms or not isinstance(base, DiagNormal):
            return None
        normal = base.base_dist
        if normal.loc.ndim != 1 or normal.loc.any() or (normal.scale != 1).any():
            return None
        dim = int(normal.loc.shape[0])
        layers = [_freeze_layer(t, dim) for t in transforms]
        if any(layer is None for layer in layers):
            return None
        return cls(dim, tuple(layers))

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """Log-density ``(n,)`` float32 of ``z`` ``(n, dim)`` float32 (call in inference mode)."""
        d, inv_bound = self.dim, 1.0 / -math.log(SLOPE)
        terms = []  # each layer's log-scales, summed once at the end: fewer ops
        for layer in self.layers:
            h = z
            for w, b in layer.hidden:
                h = torch.addmm(b, h, w).relu_()
            p = torch.addmm(layer.out[1], h, layer.out[0])
            a = p[:, d:]
            log_scale = a / a.abs().mul_(inv_bound).add_(1.0)
            z = torch.addcmul(p[:, :d], z, log_scale.exp())
            terms.append(log_scale)
        terms.append(z.square().mul_(-0.5))
        return torch.cat(terms, dim=1).sum(dim=1).sub_(0.5 * d * math.log(2 * math.pi))


def _freeze_layer(t, dim: int) -> FrozenLayer | None:
    """One MaskedAutoregressiveTransform, or None if it is not the plain affine kind."""
    if (
        not isinstance(t, MaskedAutoregressiveTransform)
        or t.univariate is not MonotonicAffineTransform
        or t.total != 2
    ):
        return None
    modules = list(t.hyper)
    linears, activations = modules[::2], modules[1::2]
    if (
        len(modules) % 2 == 0
        or not all(isinstance(m, MaskedLinear) for m in linears)
        or not all(isinstance(m, torch.nn.ReLU) for m in activations)
        or linears[0].in_features != dim
        or linears[-1].out_features != 2 * dim
    ):
        return None
    with torch.no_grad():
        pairs = [(m.mask * m.weight, m.bias) for m in linears]
        # zuko interleaves (shift, scale) per feature; put all shifts first.
        order = torch.cat([torch.arange(0, 2 * dim, 2), torch.arange(1, 2 * dim, 2)])
        pairs[-1] = (pairs[-1][0][order], pairs[-1][1][order])
        pairs = [(w.t().contiguous().clone(), b.detach().clone()) for w, b in pairs]
    return FrozenLayer(tuple(pairs[:-1]), pairs[-1])
