"""``FCNSegmenter``: the ``Segmenter`` interface around the FCN-8s network.

Data handling, in order:

* Images arrive as float32 ``(N, H, W, C)`` in ``[0, 1]``. Each band is
  normalised with the mean and standard deviation of all pixels of the pool
  given to ``fit`` (stored with the model and in checkpoints); a warm-started
  ``fit``, and any ``fit`` with a frozen encoder, keeps the statistics of the
  first one, so the weights it continues from (or keeps) see the inputs they
  were trained on. Pretrained weights see the pool's standardisation too, not
  ImageNet's: both give zero-mean, unit-variance bands.
* Images are padded at the bottom and right to a multiple of 32 by edge
  replication (labels with the ignore index), and outputs are cropped back.
* ``embed`` returns post-ReLU activations (``conv1_2`` by default; the paper
  takes conv5_1 of a pretrained VGG-16, see docs/results.md) as
  ``(N, h, w, D)`` with ``h = ceil(H / stride)``: the cells of the feature
  grid that see at least one real (non-padding) pixel.

Training: cross-entropy with ``ignore_index`` and class weights, by default
the square root of each class's inverse frequency in the pool (a class with
1 % of the pixels would otherwise vanish when a mission adds many cells of
common ones; docs/results.md, "Stability"); a random dihedral symmetry per
cell as augmentation; Adam or SGD; at most ``epochs`` passes
(``warm_start_epochs`` when a fit continues from the last one's weights, the
default from the second fit on) and ``max_steps`` steps. With ``val_fraction
> 0`` a share of the pool is held out, by default so that no class loses more
than twice that share of its pixels (``val_split: by_class``: a class in one
cell always trains); training stops after ``patience`` epochs without a lower
validation loss, and the weights of the best epoch are kept. Every random
draw (initialisation, split, shuffling, augmentation, dropout) comes from one
``torch.Generator`` seeded with ``fit``'s ``seed``.

Pretrained encoder (``pretrained``): a torchvision VGG-16 or VGG-16-BN state
dict, mapped by hand onto the 13 convolutions at every fresh fit (rules in
``novelmap_segmenter_fcn.pretrained``); the head starts from the seed.

Self-supervised pretraining (``pretrain_objective``: ``contrastive`` or
``masked``): ``pretrain`` trains the encoder on unlabelled images before the
first fit (``novelmap_segmenter_fcn.selfsup``; the pipeline hands it the
calibration map's cells). Every fresh fit then starts its encoder from the
result (the head from the seed) and normalises with the *pretraining
images'* band statistics, not the pool's, so the encoder sees inputs scaled as
it learnt them. Without warm start the result is also stored in each
checkpoint, so that a resumed run's fresh fits start from it too.

Frozen encoder (``freeze``: ``encoder`` or ``up_to:LAYER``): the frozen
stages get ``requires_grad = False``, stay out of the optimiser and in eval
mode (their batch norm keeps its running statistics). Their outputs for each
training cell and each dihedral variant augmentation draws are computed once
and reused across epochs and retrains, up to ``feature_cache_mb``
(``novelmap_segmenter_fcn.frozen``); results are bit for bit the same with
and without the cache.

Device (``device``): ``novelmap.api.resolve_device`` picks it (``auto``:
cuda, else mps, else cpu). Random draws stay on the CPU generator, so masks
and shuffles are the same on every device; kernels may still round
differently there. Everything returned is numpy on the CPU.

Monte-Carlo dropout: ``predict_proba_samples`` and ``predict_proba_moments``
run stochastic passes with the fc6/fc7 dropout active and everything else in
eval mode, for the ``mc_dropout`` novelty estimator.
"""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import warnings
import zipfile
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import ValidationError

from novelmap.api import (
    Configurable,
    EpochCallback,
    Segmenter,
    SegmenterTags,
    UserError,
    resolve_device,
)
from novelmap_segmenter_fcn.frozen import FrozenFeatures, input_key, weights_fingerprint
from novelmap_segmenter_fcn.network import (
    LAYER_NAMES,
    LAYER_STRIDES,
    OUTPUT_STRIDE,
    FCN8s,
    build_fcn8s,
    empty_fcn8s,
    freeze_boundary,
)
from novelmap_segmenter_fcn.params import FCNParams
from novelmap_segmenter_fcn.pretrained import load_into, map_encoder, read_head, read_state_dict
from novelmap_segmenter_fcn.selfsup import (
    cache_key,
    cache_path,
    encoder_state,
    pretrain_encoder,
    read_cached,
    read_tiles,
    write_cached,
)
from novelmap_segmenter_fcn.training import (
    CLASS_WEIGHT_POWERS,
    apply_symmetry,
    augment_batch,
    band_statistics,
    cell_class_pixels,
    check_images,
    check_labels,
    draw_symmetries,
    inverse_frequency_weights,
    pad_labels,
    pad_to_multiple,
    split_validation,
    split_validation_by_class,
    to_device,
    to_network_input,
    torch_runtime,
)

CHECKPOINT_FORMAT = "novelmap.segmenter.fcn"
CHECKPOINT_VERSION = 1
#: Parameters that define the network's shape; a checkpoint's values win on load.
ARCHITECTURE_PARAMS = ("width", "batch_norm", "dropout", "upsampling")


class _EmbeddingLayer:
    """``Segmenter.default_layer`` read from the ``embedding_layer`` parameter, its one
    source: an instance's value of it, and on the class its default in ``FCNParams``.
    Setting ``default_layer`` sets ``embedding_layer`` (validated, as ``set_params``)."""

    def __get__(self, obj: FCNSegmenter | None, owner: type[FCNSegmenter]) -> str:
        if obj is None:
            return owner.Params.model_fields["embedding_layer"].default
        return obj.embedding_layer

    def __set__(self, obj: FCNSegmenter, value: str) -> None:
        obj.set_params(embedding_layer=value)


class FCNSegmenter(Configurable, Segmenter):
    """FCN-8s segmenter with a VGG-16-style encoder; parameters as in ``FCNParams``
    (``FCNSegmenter.Params``), keyword-only and validated at construction.

    Fitted attributes: ``network_`` (the ``FCN8s``), ``in_channels_``,
    ``n_classes_``, ``ignore_index_``, ``band_mean_`` and ``band_std_``
    (float32 ``(C,)``), ``history_`` (one dict per epoch: ``epoch``, ``loss``,
    ``val_loss``, ``steps``), ``best_epoch_`` and ``val_indices_`` (the pool
    indices held out by the last ``fit``), ``device_`` (the ``torch.device``
    the network is on) and, with ``freeze``, ``feature_cache_info_`` (the last
    fit's cache ``hits``, ``misses``, ``entries`` and ``mib``).
    """

    #: The interface's name for the layer ``embed`` uses by default: ``embedding_layer``.
    default_layer = _EmbeddingLayer()  # type: ignore[assignment]

    Params = FCNParams

    @property
    def tags(self) -> SegmenterTags:  # type: ignore[override]
        """``pretrain_on`` follows ``pretrain_objective`` and ``pretrain_source``."""
        if self.pretrain_objective == "none":
            return SegmenterTags(pretrain_on=None)
        source = {"calibration": "calibration", "survey_upper_bound": "survey"}
        return SegmenterTags(pretrain_on=source.get(self.pretrain_source, "own"))

    def _after_init(self) -> None:
        # An explicit device this machine lacks is refused when the plugin is built.
        resolve_device(self.device, "fcn segmenter")

    @property
    def is_fitted(self) -> bool:
        return getattr(self, "network_", None) is not None

    def _check_fitted(self, what: str) -> FCN8s:
        if not self.is_fitted:
            raise RuntimeError(f"{type(self).__name__}.{what}: not fitted; call fit() or load()")
        return self.network_

    def _architecture(self) -> dict:
        return {name: getattr(self, name) for name in ARCHITECTURE_PARAMS}

    def _freeze_boundary(self) -> str | None:
        try:
            return freeze_boundary(self.freeze)
        except ValueError as exc:
            raise UserError(f"FCNSegmenter: freeze: {exc}") from None

    def _pretrained_encoder(self, in_channels: int) -> dict[str, torch.Tensor]:
        """The encoder tensors of ``pretrained`` for this band count, read once per
        path and kept (``pretrained_encoder_``), so that a retrain does not read
        the file again."""
        if self.width != 1.0:
            raise UserError(
                f"FCNSegmenter: pretrained weights need width 1.0 (VGG-16's channels), "
                f"got width {self.width}"
            )
        key = (os.fspath(self.pretrained), in_channels, bool(self.batch_norm))
        kept = getattr(self, "pretrained_encoder_", None)
        if kept is not None and kept[0] == key:
            return kept[1]
        state = read_state_dict(key[0])
        net = empty_fcn8s(in_channels, 2, **self._architecture())
        mapped = map_encoder(state, net, key[0])
        del state, net
        self.pretrained_encoder_ = (key, mapped)
        return mapped

    # -- self-supervised pretraining ------------------------------------------
    def pretrain(self, images: np.ndarray | None, *, seed: int) -> None:
        """Train the encoder on unlabelled ``images`` with ``pretrain_objective``
        (``novelmap_segmenter_fcn.selfsup``); every later fresh ``fit`` starts its
        encoder from the result and normalises with the pretraining images' band
        statistics. ``images`` is ``None`` for a raster-file ``pretrain_source``
        (read and cut into ``pretrain_tile`` px tiles here). A result in
        ``pretrain_cache_dir`` under the same key is loaded instead of trained.
        Sets ``pretrain_info_``: ``cached``, ``steps``, ``loss`` (one per step),
        ``objective``, ``source``, ``images``, ``file``."""
        if self.pretrain_objective == "none":
            return
        if images is None:
            if self.tags.pretrain_on != "own":
                raise UserError(
                    f"FCNSegmenter.pretrain: no images given for pretrain_source "
                    f"{self.pretrain_source!r}"
                )
            images = read_tiles(self.pretrain_source, self.pretrain_tile)
        images = check_images(images, "FCNSegmenter.pretrain")
        device = resolve_device(self.device, "fcn segmenter")
        params, arch = self.get_params(), self._architecture()
        bands = int(images.shape[3])
        path = None
        if self.pretrain_cache_dir is not None:
            threads = self.threads or torch.get_num_threads()  # what torch_runtime trains with
            key = cache_key(images, params, arch, seed, device.type, threads)
            path = cache_path(self.pretrain_cache_dir, key)
        payload = read_cached(path) if path is not None else None
        expected = {
            k: v.shape
            for k, v in empty_fcn8s(bands, 2, **arch).state_dict().items()
            if k.startswith("stages.")
        }
        if payload is not None and {k: v.shape for k, v in payload["encoder"].items()} != expected:
            payload = None  # not this network's encoder: train again
        cached = payload is not None
        if payload is None:
            generator = torch.Generator().manual_seed(int(seed))
            mean, std = band_statistics(images)
            with torch_runtime(self.threads, deterministic=True), _quiet_on(device):
                net = build_fcn8s(bands, 2, generator, **arch)
                net.to(device, memory_format=torch.channels_last)
                x = pad_to_multiple(to_network_input(images, mean, std), OUTPUT_STRIDE)
                losses = pretrain_encoder(net, x, params=params, generator=generator, device=device)
            payload = {
                "encoder": encoder_state(net),
                "band_mean": torch.from_numpy(mean),
                "band_std": torch.from_numpy(std),
                "loss": losses,
            }
            if path is not None:
                write_cached(path, payload)
        self.pretrain_state_ = {
            "encoder": payload["encoder"],
            "band_mean": payload["band_mean"].numpy().astype(np.float32),
            "band_std": payload["band_std"].numpy().astype(np.float32),
        }
        self.pretrain_info_ = {
            "cached": cached,
            "steps": len(payload["loss"]),
            "loss": [float(v) for v in payload["loss"]],
            "objective": self.pretrain_objective,
            "source": self.pretrain_source,
            "images": len(images),
            "file": None if path is None else str(path),
        }

    def _pretrained_state(self, bands: int) -> dict | None:
        """``pretrain``'s encoder and statistics, checked against the pool's band count."""
        state = getattr(self, "pretrain_state_", None)
        if state is not None and len(state["band_mean"]) != bands:
            raise UserError(
                f"FCNSegmenter.fit: pretrained on images of {len(state['band_mean'])} bands, "
                f"the pool has {bands}"
            )
        return state

    # -- training -----------------------------------------------------------
    def fit(
        self,
        images: np.ndarray,
        labels: np.ndarray,
        *,
        n_classes: int,
        ignore_index: int,
        seed: int,
        on_epoch: EpochCallback | None = None,
    ) -> FCNSegmenter:
        """Train on ``images`` ``(N, H, W, C)`` float in ``[0, 1]`` and ``labels`` ``(N, H, W)``.

        Without ``warm_start`` (or on the first call) the network and the band
        statistics are built afresh from ``seed``; with it, training continues
        from the current weights, which must have been fitted on the same band
        and class counts, for at most ``warm_start_epochs`` epochs (``epochs``
        if None): the pool of mission N holds mission N-1's, which the weights
        have already learnt. ``on_epoch(epoch, loss)`` gets the 1-based epoch and
        the mean training loss of its batches. The validation split, shuffling,
        augmentation and dropout all draw from the same ``seed``.

        With ``pretrained`` a fresh network's encoder is then overwritten with
        the file's weights (the head keeps the seed's initialisation). With
        ``freeze`` the frozen layers get ``requires_grad = False``, are left out
        of the optimiser and stay in eval mode; the band statistics of the
        first fit are kept (as with ``warm_start``), so the frozen layers keep
        seeing inputs normalised the same way and their outputs can be reused
        from one fit to the next (see ``novelmap_segmenter_fcn.frozen``).
        """
        images = check_images(images, "FCNSegmenter.fit")
        labels = check_labels(labels, images, n_classes, ignore_index, "FCNSegmenter.fit")
        if not (labels != ignore_index).any():
            raise UserError("FCNSegmenter.fit: every pixel of the pool has the ignore index")
        generator = torch.Generator().manual_seed(int(seed))
        warm = self.warm_start and self.is_fitted
        if warm and (self.in_channels_, self.n_classes_) != (images.shape[3], n_classes):
            raise UserError(
                f"FCNSegmenter.fit with warm_start: the model has {self.in_channels_} bands and "
                f"{self.n_classes_} classes, the new pool {images.shape[3]} bands and "
                f"{n_classes} classes"
            )
        boundary = self._freeze_boundary()
        device = resolve_device(self.device, "fcn segmenter")
        pretrained = None
        if self.pretrained is not None and not warm:
            pretrained = self._pretrained_encoder(images.shape[3])
        selfsup = None if warm else self._pretrained_state(images.shape[3])
        if selfsup is not None:
            pretrained = selfsup["encoder"]
        with torch_runtime(self.threads, deterministic=True), _quiet_on(device):
            if not warm:
                keep_statistics = (
                    boundary is not None and self.is_fitted and self.in_channels_ == images.shape[3]
                )
                if selfsup is not None:
                    # The encoder learnt on inputs normalised with these: keep them.
                    self.band_mean_ = selfsup["band_mean"].copy()
                    self.band_std_ = selfsup["band_std"].copy()
                elif not keep_statistics:
                    self.band_mean_, self.band_std_ = band_statistics(images)
                self.network_ = build_fcn8s(
                    images.shape[3], n_classes, generator, **self._architecture()
                )
                if pretrained is not None:
                    load_into(self.network_, pretrained)
                self.in_channels_, self.n_classes_ = images.shape[3], n_classes
            self.network_.to(device, memory_format=torch.channels_last)
            self.device_ = device
            self._apply_freeze(self.network_, boundary)
            self.ignore_index_ = ignore_index
            weights = None
            if self.class_weights != "none":
                power = CLASS_WEIGHT_POWERS[self.class_weights]
                weights = torch.from_numpy(
                    inverse_frequency_weights(labels, n_classes, ignore_index, power)
                ).to(device)
            x = pad_to_multiple(
                to_network_input(images, self.band_mean_, self.band_std_), OUTPUT_STRIDE
            )
            y = pad_labels(torch.from_numpy(labels), OUTPUT_STRIDE, ignore_index)
            if self.val_split == "by_class":
                train_idx, val_idx = split_validation_by_class(
                    cell_class_pixels(labels, n_classes, ignore_index), self.val_fraction, generator
                )
            else:
                train_idx, val_idx = split_validation(len(images), self.val_fraction, generator)
            if not ((y[val_idx] != ignore_index).any() and (y[train_idx] != ignore_index).any()):
                # Nothing labelled on one side of the split: train on everything,
                # without early stopping.
                train_idx, val_idx = np.arange(len(images)), val_idx[:0]
            self.val_indices_ = val_idx
            self._frozen = None
            if boundary is not None:
                self._frozen = self._prepare_frozen(x, boundary)
            try:
                epochs = self.epochs
                if warm and self.warm_start_epochs is not None:
                    epochs = self.warm_start_epochs
                self._train(x, y, train_idx, val_idx, weights, generator, on_epoch, epochs)
            finally:
                if self._frozen is not None:
                    cache = self._frozen["cache"]
                    self.feature_cache_info_ = {
                        "hits": cache.hits,
                        "misses": cache.misses,
                        "entries": len(cache.entries),
                        "mib": cache.nbytes / 2**20,
                    }
                self._frozen = None
        return self

    @staticmethod
    def _apply_freeze(net: FCN8s, boundary: str | None) -> None:
        """``requires_grad`` off for the stages up to ``boundary``, on for the rest."""
        frozen = {id(p) for m in net.frozen_modules(boundary) for p in m.parameters()}
        for param in net.parameters():
            param.requires_grad_(id(param) not in frozen)

    def _prepare_frozen(self, x: torch.Tensor, boundary: str) -> dict:
        """This fit's view of the frozen-feature cache: per-cell keys, the limit."""
        cache = getattr(self, "_feature_cache", None)
        if cache is None:
            cache = self._feature_cache = FrozenFeatures()
        cache.prepare(weights_fingerprint(self.network_, boundary, self.device_))
        return {
            "cache": cache,
            "boundary": boundary,
            "keys": [input_key(xi) for xi in x],
            "limit": int(self.feature_cache_mb) * 2**20,
        }

    def _frozen_logits(self, x: torch.Tensor, batch: np.ndarray, codes: list[int]) -> torch.Tensor:
        """Logits of cells ``batch`` under symmetries ``codes``: the frozen front from
        the cache (or computed cell by cell), the rest of the network on them."""
        f = self._frozen
        front = f["cache"].batch(
            self.network_, f["boundary"], x, batch, codes, f["keys"], self.device_, f["limit"]
        )
        return self.network_.forward_back(front, f["boundary"])

    def _make_optimizer(self, net: FCN8s) -> torch.optim.Optimizer:
        # Frozen parameters are left out: neither the step nor weight decay touches them.
        params = [p for p in net.parameters() if p.requires_grad]
        if self.optimizer == "adam":
            return torch.optim.Adam(params, lr=self.lr, weight_decay=self.weight_decay)
        if self.optimizer == "sgd":
            return torch.optim.SGD(
                params, lr=self.lr, momentum=self.momentum, weight_decay=self.weight_decay
            )
        raise UserError(f"FCNSegmenter: optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")

    def _batches(self, indices: np.ndarray, generator: torch.Generator) -> list[np.ndarray]:
        """The training indices, shuffled, in batches of ``batch_size``."""
        order = indices[torch.randperm(len(indices), generator=generator).numpy()]
        return [order[i : i + self.batch_size] for i in range(0, len(order), self.batch_size)]

    def _train(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        train_idx: np.ndarray,
        val_idx: np.ndarray,
        weights: torch.Tensor | None,
        generator: torch.Generator,
        on_epoch: EpochCallback | None,
        epochs: int,
    ) -> None:
        net = self.network_
        optimizer = self._make_optimizer(net)
        ignore = self.ignore_index_
        self.history_: list[dict] = []
        best_loss, best_state, self.best_epoch_ = math.inf, None, None
        stale, steps = 0, 0
        device = self.device_
        frozen = self._frozen
        square = x.shape[-1] == x.shape[-2]
        net.set_generator(generator)
        try:
            for epoch in range(1, epochs + 1):
                net.train()
                for module in net.frozen_modules(frozen and frozen["boundary"]):
                    module.eval()  # frozen batch norm keeps its running statistics
                losses = []
                for batch in self._batches(train_idx, generator):
                    if frozen is None:
                        xb, yb = x[batch], y[batch]
                        if self.augment:
                            xb, yb = augment_batch(xb, yb, generator)
                    else:
                        yb = y[batch]
                        codes = draw_symmetries(yb, generator) if self.augment else [0] * len(batch)
                        if self.augment:
                            yb = torch.stack(
                                [
                                    apply_symmetry(t, c, square)
                                    for t, c in zip(yb, codes, strict=True)
                                ]
                            )
                    if not (yb != ignore).any():
                        continue  # an all-unlabelled batch has no loss to descend
                    yb = yb.to(device)
                    if frozen is None:
                        logits, _ = net(to_device(xb, device))
                    else:
                        logits = self._frozen_logits(x, batch, codes)
                    loss = F.cross_entropy(logits, yb, weight=weights, ignore_index=ignore)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    losses.append(float(loss.detach()))
                    steps += 1
                    if self.max_steps is not None and steps >= self.max_steps:
                        break
                train_loss = float(np.mean(losses)) if losses else float("nan")
                val_loss = self._mean_loss(x, y, val_idx, weights) if len(val_idx) else None
                self.history_.append(
                    {"epoch": epoch, "loss": train_loss, "val_loss": val_loss, "steps": steps}
                )
                if on_epoch is not None:
                    on_epoch(epoch, train_loss)
                if val_loss is not None:
                    if val_loss < best_loss:
                        best_loss, self.best_epoch_, stale = val_loss, epoch, 0
                        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                    else:
                        stale += 1
                    if stale >= self.patience:
                        break
                if self.max_steps is not None and steps >= self.max_steps:
                    break
        finally:
            net.set_generator(None)
            net.eval()
        if best_state is not None:
            net.load_state_dict(best_state)
        else:
            self.best_epoch_ = len(self.history_)

    @torch.inference_mode()
    def _mean_loss(
        self, x: torch.Tensor, y: torch.Tensor, indices: np.ndarray, weights: torch.Tensor | None
    ) -> float:
        """Pixel-mean (weighted) cross-entropy over ``indices``, in eval mode."""
        net = self.network_
        net.eval()
        total, norm = 0.0, 0.0
        for start in range(0, len(indices), self.predict_batch_size):
            batch = indices[start : start + self.predict_batch_size]
            if getattr(self, "_frozen", None) is None:
                logits, _ = net(to_device(x[batch], self.device_))
            else:
                logits = self._frozen_logits(x, batch, [0] * len(batch))
            yb = y[batch].to(self.device_)
            total += float(
                F.cross_entropy(
                    logits, yb, weight=weights, ignore_index=self.ignore_index_, reduction="sum"
                )
            )
            valid = yb[yb != self.ignore_index_]
            norm += float(weights[valid].sum()) if weights is not None else float(valid.numel())
        return total / norm if norm > 0 else float("nan")

    # -- inference ----------------------------------------------------------
    def _check_layer(self, layer: str | None) -> str:
        layer = self.default_layer if layer is None else layer
        if layer not in LAYER_STRIDES:
            raise UserError(
                f"FCNSegmenter.embed: unknown layer {layer!r}; expected one of {', '.join(LAYER_NAMES)}"
            )
        return layer

    def _forward_batches(self, images: np.ndarray, what: str, layer: str | None, logits: bool):
        """Yield ``(slice, probabilities or None, features or None)`` per batch,
        cropped to the input size and channels last."""
        net = self._check_fitted(what)
        images = check_images(images, f"FCNSegmenter.{what}", bands=self.in_channels_)
        h, w = images.shape[1:3]
        if layer is not None:
            stride = LAYER_STRIDES[layer]
            fh, fw = -(-h // stride), -(-w // stride)
        with torch_runtime(self.threads), torch.inference_mode():
            net.eval()
            for part, x in self._input_batches(images):
                proba = feats = None
                if logits:
                    scores, out = net(x, features=() if layer is None else (layer,))
                    proba = scores[:, :, :h, :w].softmax(dim=1).permute(0, 2, 3, 1).cpu()
                    feats = out.get(layer)
                else:
                    feats = net.encode(x, layer)
                if feats is not None:
                    feats = feats[:, :, :fh, :fw].permute(0, 2, 3, 1).cpu()
                yield part, proba, feats

    def _input_batches(self, images: np.ndarray):
        """``(slice, network input)`` per batch of ``predict_batch_size`` cells: normalised,
        padded to the encoder's stride, on the network's device."""
        device = self._network_device()
        for start in range(0, len(images), self.predict_batch_size):
            part = slice(start, start + self.predict_batch_size)
            x = to_network_input(images[part], self.band_mean_, self.band_std_)
            yield part, to_device(pad_to_multiple(x, OUTPUT_STRIDE), device)

    def _network_device(self) -> torch.device:
        device = getattr(self, "device_", None)
        return device if device is not None else torch.device("cpu")

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        """Softmax probabilities ``(N, H, W, K)`` float32, ``predict_batch_size`` cells at a time."""
        batches = self._forward_batches(images, "predict_proba", None, logits=True)
        return _gather(len(images), 1, ((part, proba) for part, proba, _ in batches))[0]

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        """Post-ReLU activations of ``layer`` (default ``embedding_layer``) as
        ``(N, ceil(H / stride), ceil(W / stride), D)`` float32; the forward pass
        stops at that layer."""
        layer = self._check_layer(layer)
        batches = self._forward_batches(images, "embed", layer, logits=False)
        return _gather(len(images), 1, ((part, feats) for part, _, feats in batches))[0]

    def predict_and_embed(
        self, images: np.ndarray, layer: str | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``predict_proba`` and ``embed`` from one forward pass per batch."""
        layer = self._check_layer(layer)
        batches = self._forward_batches(images, "predict_and_embed", layer, logits=True)
        return _gather(len(images), 2, batches)

    # -- Monte-Carlo dropout -------------------------------------------------
    def _sample_batches(self, images: np.ndarray, samples: int, seed: int, what: str):
        """Yield ``(slice, distinct, probabilities)`` per batch; ``probabilities``
        iterates over ``distinct`` stochastic passes, each ``(B, K, H, W)`` on the
        network's device. ``distinct`` is ``samples``, or 1 when every dropout
        probability is 0 (all passes would be the same)."""
        net = self._check_fitted(what)
        if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
            raise UserError(
                f"FCNSegmenter.{what}: samples must be an integer >= 1, got {samples!r}"
            )
        images = check_images(images, f"FCNSegmenter.{what}", bands=self.in_channels_)
        h, w = images.shape[1:3]
        distinct = int(samples) if any(d.p > 0 for d in net.dropouts) else 1
        device = self._network_device()
        masks = None
        with torch_runtime(self.threads), torch.inference_mode():
            net.eval()
            for part, x in self._input_batches(images):
                if masks is None:
                    shape = (
                        net.fc6.conv.out_channels,
                        x.shape[-2] // OUTPUT_STRIDE,
                        x.shape[-1] // OUTPUT_STRIDE,
                    )
                    masks = net.dropout_masks(
                        distinct, shape, torch.Generator().manual_seed(int(seed))
                    )
                    # Drawn on the CPU (the same masks on every device), moved once.
                    masks = [
                        tuple(m if m is None else m.to(device) for m in pair) for pair in masks
                    ]
                passes = (
                    logits[:, :, :h, :w].softmax(dim=1) for logits in net.forward_samples(x, masks)
                )
                yield part, distinct, passes

    def predict_proba_samples(self, images: np.ndarray, samples: int, *, seed: int) -> np.ndarray:
        """Monte-Carlo dropout: ``(samples, N, H, W, K)`` float32 softmax probabilities.

        Each sample is one pass with fresh dropout masks at fc6 and fc7, with
        everything else in eval mode (batch norm on its running statistics).
        The masks come from a generator seeded with ``seed`` and are the same
        for every image of the call (sample ``s`` is one thinned network), so
        the result is deterministic and an image's probabilities do not depend
        on the other images or the batch size. With dropout 0 every sample is
        ``predict_proba``'s output. Memory grows with ``samples``:
        ``predict_proba_moments`` keeps only the running means.
        """
        out = None
        for part, distinct, passes in self._sample_batches(
            images, samples, seed, "predict_proba_samples"
        ):
            for s, proba in enumerate(passes):
                proba = proba.permute(0, 2, 3, 1).cpu().numpy()
                if out is None:
                    out = np.empty((samples, len(images), *proba.shape[1:]), dtype=np.float32)
                out[s, part] = proba
            if distinct == 1:
                out[1:, part] = out[0, part]
        return out

    def predict_proba_moments(
        self, images: np.ndarray, samples: int, *, seed: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Monte-Carlo dropout statistics of ``predict_proba_samples`` without holding the samples.

        Returns float32 ``(mean_proba (N, H, W, K), predictive_entropy (N, H, W),
        expected_entropy (N, H, W))``: the mean of the samples' probabilities,
        the entropy of that mean, and the mean of each sample's entropy, in
        nats. Their difference is the mutual information between the
        prediction and the dropout masks (BALD); it is exactly 0 with dropout
        0, where every pass is the same. Same masks as
        ``predict_proba_samples`` for the same ``seed``.
        """
        mean_out = pred_out = exp_out = None
        for part, distinct, passes in self._sample_batches(
            images, samples, seed, "predict_proba_moments"
        ):
            total = expected = None
            for proba in passes:
                entropy = -torch.special.xlogy(proba, proba).sum(dim=1)
                total = proba.clone() if total is None else total.add_(proba)
                expected = entropy if expected is None else expected.add_(entropy)
            mean = total / distinct
            predictive = -torch.special.xlogy(mean, mean).sum(dim=1)
            expected = expected / distinct
            if mean_out is None:
                n, (hh, ww), k = len(images), mean.shape[-2:], mean.shape[1]
                mean_out = np.empty((n, hh, ww, k), dtype=np.float32)
                pred_out = np.empty((n, hh, ww), dtype=np.float32)
                exp_out = np.empty((n, hh, ww), dtype=np.float32)
            mean_out[part] = mean.permute(0, 2, 3, 1).cpu().numpy()
            pred_out[part] = predictive.cpu().numpy()
            exp_out[part] = expected.cpu().numpy()
        return mean_out, pred_out, exp_out

    # -- checkpoints --------------------------------------------------------
    def save(self, path: str) -> None:
        """Write the weights, parameters and normalisation statistics with ``torch.save``.

        Everything in the file is a tensor or a plain Python value, so ``load``
        reads it with ``weights_only=True`` (no code is unpickled).
        """
        net = self._check_fitted("save")
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "params": self.get_params(),
            "in_channels": int(self.in_channels_),
            "n_classes": int(self.n_classes_),
            "ignore_index": int(self.ignore_index_),
            "band_mean": torch.from_numpy(np.asarray(self.band_mean_, dtype=np.float32)),
            "band_std": torch.from_numpy(np.asarray(self.band_std_, dtype=np.float32)),
            "history": list(getattr(self, "history_", [])),
            "best_epoch": getattr(self, "best_epoch_", None),
            "state_dict": _on_cpu(net.state_dict()),
        }
        state = getattr(self, "pretrain_state_", None)
        if state is not None and not self.warm_start:
            # Every fresh fit starts from it again; a resumed run has no other copy.
            payload["pretrain"] = {
                "encoder": state["encoder"],
                "band_mean": torch.from_numpy(state["band_mean"]),
                "band_std": torch.from_numpy(state["band_std"]),
            }
        torch.save(payload, os.fspath(path))

    def load(self, path: str) -> FCNSegmenter:
        """Read a checkpoint written by ``save``.

        The network's shape parameters (``width``, ``batch_norm``, ``dropout``,
        ``upsampling``) are taken from the checkpoint; training and runtime
        parameters stay as this instance has them, so a loaded model can be
        fine-tuned with ``warm_start=True``. The file is read with
        ``weights_only=True``; anything that is not a checkpoint ``save`` wrote
        (empty, truncated, another format, pickled objects, another dict
        layout, weights of other shapes) is a one-line ``UserError``
        ``"<path>: not a novelmap fcn checkpoint (<reason>)"``, and this
        instance is left as it was. ``held_out()`` is ``None`` after a load:
        the checkpoint does not record the split.
        """
        path = os.fspath(path)
        device = resolve_device(self.device, "fcn segmenter")
        payload = _read_checkpoint(path)
        fields = _checkpoint_fields(payload, path)
        arch = fields["architecture"]
        net = empty_fcn8s(fields["in_channels"], fields["n_classes"], **arch)
        problem = _state_dict_mismatch(net.state_dict(), payload["state_dict"])
        if problem is None:
            try:
                net.load_state_dict(payload["state_dict"])
            except (RuntimeError, TypeError, ValueError) as exc:
                problem = f"weights do not fit the network: {type(exc).__name__}"
        selfsup = fields["pretrain"]
        if problem is None and selfsup is not None:
            want = {
                k: tuple(v.shape) for k, v in net.state_dict().items() if k.startswith("stages.")
            }
            if {k: tuple(v.shape) for k, v in selfsup["encoder"].items()} != want:
                problem = "pretrain entry holds another network's encoder"
        if problem is not None:
            raise _not_a_checkpoint(path, problem)
        net.eval()
        for name, value in arch.items():
            setattr(self, name, value)
        self.network_ = net.to(device, memory_format=torch.channels_last)
        self.device_ = device
        self.in_channels_ = fields["in_channels"]
        self.n_classes_ = fields["n_classes"]
        self.ignore_index_ = fields["ignore_index"]
        self.band_mean_ = fields["band_mean"]
        self.band_std_ = fields["band_std"]
        self.history_ = fields["history"]
        self.best_epoch_ = fields["best_epoch"]
        self.val_indices_ = None  # the checkpoint does not record the split
        self.pretrain_state_ = fields["pretrain"]
        return self

    def held_out(self) -> np.ndarray | None:
        """The pool indices the last ``fit`` held out for early stopping, as an
        int64 array (a copy), or ``None`` when the model is not fitted, was
        loaded from a checkpoint, or the split was empty (``val_fraction`` 0,
        or too few labelled cells)."""
        indices = getattr(self, "val_indices_", None)
        if not self.is_fitted or indices is None or len(indices) == 0:
            return None
        return np.array(indices, dtype=np.int64)


def _on_cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A state dict with every tensor on the CPU (the same tensors when they are)."""
    return {k: v if v.device.type == "cpu" else v.cpu() for k, v in state.items()}


@contextlib.contextmanager
def _quiet_on(device: torch.device) -> Iterator[None]:
    """On an accelerator: cuBLAS's reproducible workspace, and no warning per step
    from kernels without a deterministic implementation (deterministic mode is
    warn-only). Nothing on the CPU."""
    if device.type == "cpu":
        yield
        return
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*deterministic.*")
        yield


# -- checkpoint reading ---------------------------------------------------------
#: Every key ``save`` writes and ``load`` needs.
_CHECKPOINT_KEYS = (
    "format",
    "version",
    "params",
    "in_channels",
    "n_classes",
    "ignore_index",
    "band_mean",
    "band_std",
    "history",
    "best_epoch",
    "state_dict",
)
_ZIP_MAGIC = b"PK\x03\x04"


def _not_a_checkpoint(path: str, reason: str) -> UserError:
    return UserError(f"{path}: not a novelmap fcn checkpoint ({reason})")


def _read_checkpoint(path: str) -> object:
    """``torch.load(path, weights_only=True)``, every refusal in novelmap's words.

    ``save`` always writes torch's zip format, so anything else is refused
    before torch reads it; torch's own messages (and its advice to switch
    ``weights_only`` off) are never passed on.
    """
    head = read_head(path, "checkpoint", _not_a_checkpoint)
    if head != _ZIP_MAGIC:
        raise _not_a_checkpoint(path, "not a torch zip archive")
    if not zipfile.is_zipfile(path):
        raise _not_a_checkpoint(path, "truncated or damaged zip archive")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on pickle protocols
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        reason = "it holds Python objects other than tensors and plain values"
    except RuntimeError:
        reason = "a zip archive torch cannot read as a checkpoint"
    except (EOFError, zipfile.BadZipFile):
        reason = "truncated or damaged zip archive"
    except OSError as exc:
        reason = f"cannot read it: {exc.strerror or type(exc).__name__}"
    except Exception as exc:  # whatever else torch's reader trips over
        reason = f"torch cannot read it ({type(exc).__name__})"
    raise _not_a_checkpoint(path, reason)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _checkpoint_fields(payload: object, path: str) -> dict:
    """The checked contents of a loaded payload; a ``UserError`` naming the first problem."""
    if not isinstance(payload, dict):
        raise _not_a_checkpoint(path, f"it holds a {type(payload).__name__}, not a dict")
    if payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format")
        reason = (
            f"format {found!r}, expected {CHECKPOINT_FORMAT!r}"
            if isinstance(found, str)
            else f"no format {CHECKPOINT_FORMAT!r} entry"
        )
        raise _not_a_checkpoint(path, reason)
    if payload.get("version") != CHECKPOINT_VERSION:
        raise UserError(
            f"{path}: novelmap fcn checkpoint version {payload.get('version')!r}; "
            f"this novelmap reads version {CHECKPOINT_VERSION}"
        )
    missing = [key for key in _CHECKPOINT_KEYS if key not in payload]
    if missing:
        raise _not_a_checkpoint(path, f"missing {', '.join(missing)}")
    for key in ("in_channels", "n_classes"):
        if not _is_int(payload[key]) or payload[key] < 1:
            raise _not_a_checkpoint(path, f"{key} is {payload[key]!r}, expected an integer >= 1")
    if not _is_int(payload["ignore_index"]):
        raise _not_a_checkpoint(path, f"ignore_index is {payload['ignore_index']!r}")
    params = payload["params"]
    if not isinstance(params, dict) or any(k not in params for k in ARCHITECTURE_PARAMS):
        raise _not_a_checkpoint(path, f"params lack one of {', '.join(ARCHITECTURE_PARAMS)}")
    arch = {name: params[name] for name in ARCHITECTURE_PARAMS}
    try:
        arch = FCNParams(**arch).model_dump(include=set(ARCHITECTURE_PARAMS))
    except ValidationError as exc:
        bad = ".".join(map(str, exc.errors()[0]["loc"]))
        raise _not_a_checkpoint(path, f"invalid network parameter {bad}") from None
    stats = {}
    for key in ("band_mean", "band_std"):
        value = payload[key]
        if (
            not isinstance(value, torch.Tensor)
            or not value.is_floating_point()
            or tuple(value.shape) != (payload["in_channels"],)
        ):
            raise _not_a_checkpoint(
                path, f"{key} is not a float tensor of {payload['in_channels']} bands"
            )
        stats[key] = value.to(torch.float32).numpy()
    if not isinstance(payload["state_dict"], dict):
        raise _not_a_checkpoint(path, "state_dict is not a dict")
    history, best = payload["history"], payload["best_epoch"]
    if not isinstance(history, list) or not (best is None or _is_int(best)):
        raise _not_a_checkpoint(path, "history or best_epoch of another layout")
    return {
        "architecture": arch,
        "pretrain": _pretrain_entry(payload.get("pretrain"), payload["in_channels"], path),
        "in_channels": payload["in_channels"],
        "n_classes": payload["n_classes"],
        "ignore_index": payload["ignore_index"],
        "history": history,
        "best_epoch": best,
        **stats,
    }


def _pretrain_entry(entry: object, bands: int, path: str) -> dict | None:
    """The optional ``pretrain`` entry ``save`` writes without warm start, checked."""
    if entry is None:
        return None
    ok = (
        isinstance(entry, dict)
        and isinstance(entry.get("encoder"), dict)
        and all(isinstance(v, torch.Tensor) for v in entry["encoder"].values())
        and all(
            isinstance(entry.get(k), torch.Tensor) and tuple(entry[k].shape) == (bands,)
            for k in ("band_mean", "band_std")
        )
    )
    if not ok:
        raise _not_a_checkpoint(path, "pretrain entry of another layout")
    return {
        "encoder": entry["encoder"],
        "band_mean": entry["band_mean"].to(torch.float32).numpy(),
        "band_std": entry["band_std"].to(torch.float32).numpy(),
    }


def _state_dict_mismatch(expected: dict, found: dict) -> str | None:
    """What keeps ``found`` from loading into a network with ``expected``, in one line."""
    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing, e.g. {missing[0]}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected, e.g. {unexpected[0]}")
        return f"weights of another network: {'; '.join(parts)}"
    for key, want in expected.items():
        got = found[key]
        if not isinstance(got, torch.Tensor):
            return f"weights of another network: {key} is a {type(got).__name__}"
        if tuple(got.shape) != tuple(want.shape):
            return (
                f"weights of another shape: {key} is {tuple(got.shape)}, "
                f"the network needs {tuple(want.shape)}"
            )
    return None


def _gather(n: int, k: int, batches) -> tuple[np.ndarray | None, ...]:
    """The ``k`` tensors of ``(slice, tensor, ...)`` batches, each stacked into one
    float32 array of ``n`` rows (allocated from the first batch's shapes; None each
    without a batch)."""
    out: tuple[np.ndarray, ...] | None = None
    for part, *tensors in batches:
        if out is None:
            out = tuple(np.empty((n, *t.shape[1:]), dtype=np.float32) for t in tensors)
        for array, tensor in zip(out, tensors, strict=True):
            array[part] = tensor.numpy()
    return out if out is not None else (None,) * k
