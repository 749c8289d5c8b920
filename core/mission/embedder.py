"""The frozen embedder (``embedding.source: frozen``): embeddings that do not move
with the segmenter's training.

Novelty estimators and diversity rules compare cells by the segmenter's
``embed``. The segmenter is retrained every mission, so those vectors move
with it, and a class it has seen a few patches of soon looks familiar
whether or not it has learnt it (issue 23). With ``embedding.source:
frozen`` a second instance of the segmenter plugin, built with
``embedding.params`` over the segmenter's own params, is pretrained where
those params ask (on the imagery its tags name), fitted once on the first
labelled pool (``mission.learn.fit_embedder``), and never fitted again. :class:`FrozenEmbeddings` is what the
estimator and the acquisition rule then get: ``embed`` from the frozen copy,
everything else (probabilities, Monte-Carlo passes, held-out cells) from the
segmenter. With the fcn's ``freeze: encoder`` the copy's encoder keeps its
seeded initial or self-supervised weights, so its embeddings use no label.

The fit uses one derived seed, whatever the mission, so a resumed run or a
restarted service refits the same copy from the same first pool.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from novelmap.interfaces import Segmenter


class FrozenEmbeddings(Segmenter):
    """The segmenter ``inner``, but ``embed`` answered by ``embedder``."""

    def __init__(self, inner: Segmenter, embedder: Segmenter) -> None:
        self.inner = inner
        self.embedder = embedder

    @property
    def default_layer(self) -> str:  # type: ignore[override]
        return self.embedder.default_layer

    def fit(self, images: np.ndarray, labels: np.ndarray, **options: Any) -> Segmenter:
        self.inner.fit(images, labels, **options)
        return self

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        return self.inner.predict_proba(images)

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        return self.embedder.embed(images, layer)

    def predict_and_embed(
        self, images: np.ndarray, layer: str | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.inner.predict_proba(images), self.embedder.embed(images, layer)

    def held_out(self) -> np.ndarray | None:
        return self.inner.held_out()

    def save(self, path: str) -> None:
        self.inner.save(path)

    def load(self, path: str) -> Segmenter:
        self.inner.load(path)
        return self

    def __getattr__(self, name: str) -> Any:
        # The segmenter's own extras (e.g. the fcn's Monte-Carlo dropout passes).
        if name in ("inner", "embedder"):
            raise AttributeError(name)
        return getattr(self.inner, name)
