"""Normalizing-flow novelty: the negative log-density of a patch embedding.

The pool's patch embeddings (layer ``layer``, by default the segmenter's
``default_layer``, pooled to the ``patch_grid`` as ``knn`` pools them) are
PCA-whitened to ``pca_dim`` dimensions (see ``whitening``), and a masked
autoregressive flow is fitted to them by maximum likelihood on a random
1 - ``val_fraction`` of the vectors, with early stopping on the rest and at
most ``max_steps`` optimisation steps, so the fit time is bounded whatever
the pool size (see ``training``). A patch's novelty is

    novelty = -log p_Z(z),   z = whiten(embedding)

the flow's negative log-density **in the whitened space** (nats). The
whitening Jacobian is *not* included: it is the constant
``-1/2 sum log lambda`` for a fitted pool, so it shifts every score alike and
changes no ranking, and leaving it out keeps scores comparable in scale
across pools. :meth:`FlowNovelty.log_density` gives either space.

Scoring is the segmenter's embedding plus one matrix product and one flow
pass; no sampling, no iterations. The pass runs on ``frozen_``, a copy of
the fitted weights taken once (see ``frozen``): zuko's ``log_prob`` gives
the same scores up to float32 rounding at about three times the cost. Scores are in nats and unbounded (typically
tens for a 32-dimensional space), unlike the kNN distances in ``[0, 2]``;
the thresholds alpha and beta are quantiles and follow the scale, but a
planner gain applied to the raw heatmap gradient does not.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from novelmap.api import Configurable, PatchEmbeddingEstimator, PooledEmbeddingParams, UserError
from novelmap_novelty_flow.frozen import FrozenMAF
from novelmap_novelty_flow.training import FlowConfig, train_flow
from novelmap_novelty_flow.whitening import PCAWhitener

#: Fewest pool vectors a flow is fitted on (a few for validation, the rest for PCA and training).
MIN_POOL_VECTORS = 8


class FlowParams(PooledEmbeddingParams):
    """Parameters of the normalizing-flow novelty estimator."""

    pca_dim: int | None = Field(
        32, ge=2, description="PCA-whitened dimension the flow models; null = full embedding"
    )
    transforms: int = Field(3, ge=1, description="number of masked autoregressive layers")
    hidden_features: int = Field(64, ge=1, description="width of each layer's hidden MLP")
    hidden_layers: int = Field(2, ge=1, description="hidden layers per autoregressive MLP")
    learning_rate: float = Field(3e-3, gt=0, description="Adam learning rate")
    train_batch_size: int = Field(512, ge=1, description="vectors per optimisation step")
    max_steps: int = Field(
        1000, ge=1, description="upper bound on optimisation steps (bounds the fit time)"
    )
    patience: int = Field(5, ge=1, description="epochs without validation gain before stopping")
    val_fraction: float = Field(
        0.1, gt=0, lt=1, description="share of pool vectors held out for early stopping"
    )
    max_pool: int | None = Field(
        None, ge=MIN_POOL_VECTORS, description="cap on pool vectors, seeded subsample; null = all"
    )


class FlowNovelty(Configurable, PatchEmbeddingEstimator):
    """Negative log-density of a MAF on PCA-whitened embeddings (see module docstring).

    ``fit`` and ``score`` are ``PatchEmbeddingEstimator``'s: they embed the
    pool or the images and call :meth:`fit_vectors` or :meth:`novelty`.
    """

    Params = FlowParams
    who = "flow novelty"

    # -- fitting -------------------------------------------------------------
    def fit_vectors(self, vectors: np.ndarray, *, seed: int) -> FlowNovelty:
        """Fit whitening and flow on raw embedding vectors ``(n, D)`` (no segmenter needed)."""
        x = np.asarray(vectors, dtype=np.float32)
        if x.ndim != 2 or x.shape[0] < MIN_POOL_VECTORS or x.shape[1] < 2:
            raise UserError(
                f"flow novelty fit: expected at least {MIN_POOL_VECTORS} embedding vectors of "
                f"dimension >= 2, got shape {x.shape}"
            )
        rng = np.random.default_rng(seed)
        if self.max_pool is not None and len(x) > self.max_pool:
            x = x[np.sort(rng.choice(len(x), size=self.max_pool, replace=False))]
        order = rng.permutation(len(x))
        n_val = min(max(1, round(self.val_fraction * len(x))), len(x) - 3)
        train, val = x[order[n_val:]], x[order[:n_val]]
        # Whitening is fitted on the training split only, so validation stays held out.
        self.whitener_ = PCAWhitener.fit(train, self.pca_dim)
        config = FlowConfig(
            transforms=self.transforms,
            hidden_features=self.hidden_features,
            hidden_layers=self.hidden_layers,
            learning_rate=self.learning_rate,
            batch_size=self.train_batch_size,
            max_steps=self.max_steps,
            patience=self.patience,
        )
        self.flow_, self.training_log_ = train_flow(
            self.whitener_.transform(train), self.whitener_.transform(val), config, seed
        )
        # Scoring's fast path: the fitted weights, masked and transposed once (see ``frozen``).
        self.frozen_ = FrozenMAF.from_flow(self.flow_)
        self.pool_size_ = len(x)
        return self

    # -- scoring -------------------------------------------------------------
    def novelty(self, vectors: np.ndarray) -> np.ndarray:
        """``-log p_Z(z)`` of raw embedding vectors ``(n, D)``, float32 ``(n,)``."""
        if not hasattr(self, "flow_"):
            raise RuntimeError("FlowNovelty.novelty called before fit")
        return np.negative(self._whitened_log_p(vectors))

    def log_density(
        self, vectors: np.ndarray, space: Literal["whitened", "projected"] = "whitened"
    ) -> np.ndarray:
        """Log-density ``(n,)`` float64 of raw embedding vectors under the fitted model.

        ``whitened``: of ``z`` under the flow (what novelty uses).
        ``projected``: of the principal coordinates ``y``, i.e. with the
        whitening Jacobian added; with ``pca_dim`` null (or >= D) this is the
        density of the embeddings themselves.
        """
        if not hasattr(self, "flow_"):
            raise RuntimeError("FlowNovelty.log_density called before fit")
        if space not in ("whitened", "projected"):
            raise UserError(
                f"flow log-density: space must be 'whitened' or 'projected', got {space!r}"
            )
        log_p = self._whitened_log_p(vectors).astype(np.float64)
        if space == "projected":
            log_p = log_p + self.whitener_.log_det_jacobian
        return log_p

    def _whitened_log_p(self, vectors: np.ndarray) -> np.ndarray:
        """``log p_Z(z)`` float32 ``(n,)``: the frozen fast path, else zuko's own."""
        z = torch.from_numpy(self.whitener_.transform(vectors))
        frozen = getattr(self, "frozen_", None)
        with torch.inference_mode():
            log_p = self.flow_().log_prob(z) if frozen is None else frozen.log_prob(z)
        return log_p.numpy()
