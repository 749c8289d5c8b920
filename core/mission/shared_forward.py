"""One forward pass per cell for the whole-map work after a mission.

After each mission the loop predicts every survey cell (evaluation) and
scores every survey cell for the novelty map. Both need the segmenter's
forward pass over the same images; estimators that embed call
``segmenter.embed`` and the evaluation calls ``predict_proba``. The loop
hands estimators a :class:`SharedForward` around its segmenter: outside
:meth:`SharedForward.sharing` it only passes calls through; inside, the
first ``embed`` of a batch runs ``predict_and_embed`` once and a following
``predict_proba`` (or ``embed`` of the same layer) of the *same array* is
answered from that pass.

"The same array" is the same memory: data pointer, shape, strides and dtype
of a batch that the cache keeps alive, so the memory cannot have been
reused for another batch. Only the last batch is kept.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from novelmap.interfaces import Segmenter


def _memory_key(images: np.ndarray) -> tuple | None:
    if not isinstance(images, np.ndarray):
        return None
    return (images.__array_interface__["data"][0], images.shape, images.strides, images.dtype.str)


class SharedForward(Segmenter):
    """A segmenter that forwards every call to ``inner``, sharing passes inside :meth:`sharing`."""

    def __init__(self, inner: Segmenter) -> None:
        self.inner = inner
        self._sharing = False
        self._clear()
        #: Forward passes answered from the cache (for tests and benchmarks).
        self.shared_calls = 0

    def _clear(self) -> None:
        self._batch: np.ndarray | None = None
        self._key: tuple | None = None
        self._proba: np.ndarray | None = None
        self._embeddings: dict[str | None, np.ndarray] = {}

    @contextlib.contextmanager
    def sharing(self) -> Iterator[None]:
        """Within this block, the passes over one batch are shared between calls."""
        self._sharing = True
        try:
            yield
        finally:
            self._sharing = False
            self._clear()

    def _cached(self, images: np.ndarray) -> bool:
        if not self._sharing:
            return False
        key = _memory_key(images)
        if key is None:
            return False
        if key == self._key:
            return True
        self._clear()
        self._batch, self._key = images, key  # kept alive: its memory is not reused
        return False

    # -- the interface -------------------------------------------------------
    @property
    def default_layer(self) -> str:  # type: ignore[override]
        return self.inner.default_layer

    def fit(self, images: np.ndarray, labels: np.ndarray, **options: Any) -> Segmenter:
        self._clear()
        self.inner.fit(images, labels, **options)
        return self

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        if self._cached(images) and self._proba is not None:
            self.shared_calls += 1
            return self._proba
        proba = self.inner.predict_proba(images)
        if self._sharing:
            self._proba = proba
        return proba

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        if self._cached(images):
            if layer in self._embeddings:
                self.shared_calls += 1
                return self._embeddings[layer]
            if self._proba is not None:  # the prediction came first: embed on its own
                self._embeddings[layer] = self.inner.embed(images, layer)
                return self._embeddings[layer]
        if not self._sharing:
            return self.inner.embed(images, layer)
        self._proba, self._embeddings[layer] = self.inner.predict_and_embed(images, layer)
        return self._embeddings[layer]

    def predict_and_embed(
        self, images: np.ndarray, layer: str | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if not self._sharing:
            return self.inner.predict_and_embed(images, layer)
        embedding = self.embed(images, layer)
        return self.predict_proba(images), embedding

    def held_out(self) -> np.ndarray | None:
        return self.inner.held_out()

    def save(self, path: str) -> None:
        self.inner.save(path)

    def load(self, path: str) -> Segmenter:
        self._clear()
        self.inner.load(path)
        return self

    def __getattr__(self, name: str) -> Any:
        # A segmenter's own extras (e.g. the fcn's Monte-Carlo dropout passes).
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)
