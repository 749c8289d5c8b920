"""PCA whitening: the fixed linear map from embeddings to the flow's input space.

With the pool mean ``mu``, the top ``d`` eigenvectors ``V`` (``D x d``) of the
pool covariance and their eigenvalues ``lambda``::

    y = V^T (x - mu)          projected coordinates (an isometry onto the PCA subspace)
    z = y / sqrt(lambda)      whitened coordinates: zero mean, unit covariance on the pool

Densities in the two spaces differ by the Jacobian of ``y -> z``, a constant::

    log p_Y(y) = log p_Z(z) + log_det_jacobian,   log_det_jacobian = -1/2 sum log lambda

For ``d == D`` the projection is a rotation (|det V| = 1), so ``p_Y`` is the
density of the embeddings themselves; for ``d < D`` it is the density of their
top-``d`` principal coordinates (a marginal, no density on the full space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from novelmap.api import UserError

#: Eigenvalues below this fraction of the largest are floored to it, so that a
#: direction without variance (a dead feature) is not blown up to infinity.
RELATIVE_VARIANCE_FLOOR = 1e-6


@dataclass(frozen=True)
class PCAWhitener:
    """A fitted whitening map; build it with :meth:`fit`."""

    mean: np.ndarray  # (D,)
    components: np.ndarray  # (D, d), orthonormal columns, largest variance first
    variances: np.ndarray  # (d,)

    @classmethod
    def fit(cls, vectors: np.ndarray, dim: int | None = None) -> PCAWhitener:
        """Fit on ``vectors`` ``(n, D)``, keeping ``dim`` components (None = all ``D``).

        ``dim`` is lowered to ``n - 1`` where the pool is too small for a
        full-rank covariance.
        """
        x = np.asarray(vectors, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] < 2:
            raise UserError(
                f"PCA whitening: expected at least 2 vectors of shape (n, D), got shape {x.shape}"
            )
        n, full = x.shape
        dim = full if dim is None else dim
        if dim < 1:
            raise UserError(f"PCA whitening: dimension must be >= 1, got {dim}")
        dim = min(dim, full, n - 1)
        mean = x.mean(axis=0)
        cov = np.cov(x - mean, rowvar=False, ddof=1).reshape(full, full)
        eigvals, eigvecs = np.linalg.eigh(cov)  # ascending
        order = np.argsort(eigvals)[::-1][:dim]
        eigvals, eigvecs = eigvals[order], eigvecs[:, order]
        # Fix each eigenvector's sign (largest entry positive) so the map is reproducible.
        signs = np.sign(eigvecs[np.abs(eigvecs).argmax(axis=0), np.arange(dim)])
        eigvecs = eigvecs * np.where(signs == 0, 1.0, signs)
        floor = max(float(eigvals[0]) * RELATIVE_VARIANCE_FLOOR, np.finfo(np.float64).tiny)
        return cls(mean, eigvecs, np.maximum(eigvals, floor))

    @property
    def input_dim(self) -> int:
        return int(self.mean.shape[0])

    @property
    def dim(self) -> int:
        return int(self.variances.shape[0])

    @property
    def log_det_jacobian(self) -> float:
        """``log |det dz/dy|``, the constant that turns whitened log-densities into projected ones."""
        return float(-0.5 * np.log(self.variances).sum())

    def project(self, vectors: np.ndarray) -> np.ndarray:
        """Principal coordinates ``y`` ``(n, d)``."""
        x = np.asarray(vectors, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise UserError(
                f"PCA whitening: expected vectors of shape (n, {self.input_dim}), got {x.shape}"
            )
        return (x - self.mean) @ self.components

    def transform(self, vectors: np.ndarray) -> np.ndarray:
        """Whitened coordinates ``z`` ``(n, d)`` float32."""
        return (self.project(vectors) / np.sqrt(self.variances)).astype(np.float32)
