"""A Gaussian fitted to feature vectors, and the Mahalanobis distance under it.

Pure numpy, no novelmap: the statistics can be tested on plain arrays.

The covariance is the maximum-likelihood estimate ``S = X^T X / n`` of the
centred vectors ``X`` (``n x p``), shrunk towards the scaled identity
``mu * I`` with ``mu = trace(S) / p``::

    Sigma = (1 - s) * S + s * mu * I

Shrinkage keeps ``Sigma`` invertible and well conditioned when there are few
vectors per dimension, which is the usual case for the first missions: the
labelled pool holds a few hundred patches of 64 or more dimensions. The
intensity ``s`` is either fixed or the Ledoit-Wolf estimate, the ``s`` that
minimises the expected Frobenius error of ``Sigma`` (Ledoit & Wolf, "A
well-conditioned estimator for large-dimensional covariance matrices",
J. Multivariate Analysis 88, 2004), computed as scikit-learn does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Eigenvalues of ``Sigma`` are raised to at least this fraction of ``mu``. Only
#: unshrunk fits (``s = 0``) of rank-deficient data get near it; it keeps their
#: distances finite instead of dividing by rounding noise.
EIGENVALUE_FLOOR = 1e-9


@dataclass(frozen=True, eq=False)
class Gaussian:
    """Mean ``(p,)`` and whitening matrix ``(p, p)``, with ``W W^T = Sigma^-1``."""

    mean: np.ndarray
    whitening: np.ndarray
    #: The shrinkage intensity used, in ``[0, 1]``.
    shrinkage: float

    def distance(self, vectors: np.ndarray) -> np.ndarray:
        """Mahalanobis distance ``sqrt((x - m)^T Sigma^-1 (x - m))`` of each row, ``(n,)``."""
        z = (np.asarray(vectors, dtype=np.float64) - self.mean) @ self.whitening
        return np.sqrt(np.einsum("ij,ij->i", z, z))


def ledoit_wolf_shrinkage(centred: np.ndarray) -> float:
    """The Ledoit-Wolf shrinkage intensity of centred vectors ``(n, p)``, in ``[0, 1]``.

    ``s = min(b2, d2) / d2`` with ``d2 = ||S - mu I||_F^2 / p`` (how far ``S``
    is from the target) and ``b2 = sum_k ||x_k x_k^T - S||_F^2 / (n^2 p)`` (how
    noisy ``S`` is). Both sums are written with norms so that no ``p x p``
    matrix per vector is formed.
    """
    x = np.asarray(centred, dtype=np.float64)
    n, p = x.shape
    cov = x.T @ x / n
    mu = np.trace(cov) / p
    d2 = (np.sum(cov**2) - 2 * mu * np.trace(cov) + p * mu**2) / p
    # sum_k ||x_k x_k^T||_F^2 = sum_k ||x_k||^4, and the mean of x_k x_k^T is S.
    b2 = (np.sum(np.sum(x**2, axis=1) ** 2) / n - np.sum(cov**2)) / (n * p)
    b2 = min(b2, d2)
    # d2 == 0: S already is a multiple of the identity, nothing to shrink.
    return 0.0 if d2 <= 0 else float(max(b2, 0.0) / d2)


def fit_gaussian(vectors: np.ndarray, shrinkage: float | None = None) -> Gaussian:
    """Fit mean and shrunk covariance to ``vectors`` ``(n, p)``, ``n >= 1``.

    ``shrinkage`` is the intensity ``s`` in ``[0, 1]``; ``None`` estimates it
    (Ledoit-Wolf). Vectors without any spread (one vector, or all equal) have
    ``S = 0``; the covariance is then the identity, so that distances are
    Euclidean rather than infinite.
    """
    x = np.asarray(vectors, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"expected vectors of shape (n >= 1, p), got shape {x.shape}")
    if shrinkage is not None and not 0.0 <= shrinkage <= 1.0:
        raise ValueError(f"shrinkage must lie in [0, 1], got {shrinkage}")
    n, p = x.shape
    mean = x.mean(axis=0)
    centred = x - mean
    cov = centred.T @ centred / n
    mu = np.trace(cov) / p
    if mu <= 0:
        return Gaussian(mean, np.eye(p), 0.0 if shrinkage is None else float(shrinkage))
    s = ledoit_wolf_shrinkage(centred) if shrinkage is None else float(shrinkage)
    sigma = (1.0 - s) * cov + s * mu * np.eye(p)
    eigenvalues, eigenvectors = np.linalg.eigh(sigma)
    eigenvalues = np.maximum(eigenvalues, EIGENVALUE_FLOOR * mu)
    # Sigma = V diag(l) V^T, so W = V diag(l^-1/2) gives W W^T = Sigma^-1.
    return Gaussian(mean, eigenvectors / np.sqrt(eigenvalues), s)
