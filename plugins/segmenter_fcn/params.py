"""Parameters of the ``fcn`` segmenter plugin (validated from ``segmenter.params``)."""

from __future__ import annotations

import os
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from novelmap.api import DEVICE_NAMES
from novelmap_segmenter_fcn.network import LAYER_NAMES, freeze_boundary

LayerName = Literal[LAYER_NAMES]  # type: ignore[valid-type]
DeviceName = Literal[DEVICE_NAMES]  # type: ignore[valid-type]
#: The keyword sources of ``pretrain_source``; anything else must be a raster file.
PRETRAIN_SOURCES = ("calibration", "survey_upper_bound")


class FCNParams(BaseModel):
    """FCN-8s segmenter; the defaults retrain on 200 cells of 128 px in about a minute on 2 cores."""

    model_config = ConfigDict(extra="forbid")

    # -- network ------------------------------------------------------------
    width: float = Field(
        0.125, gt=0, le=1.0, description="channel multiplier; 1.0 is VGG-16 (64-128-256-512-512)"
    )
    batch_norm: bool = Field(True, description="batch norm between each convolution and its ReLU")
    dropout: float = Field(0.1, ge=0, lt=1, description="dropout probability after fc6 and fc7")
    upsampling: Literal["learned", "bilinear"] = Field(
        "learned", description="transposed convolutions (bilinear-initialised) or fixed bilinear"
    )
    embedding_layer: LayerName = Field(
        "conv1_2", description="layer whose post-ReLU activations embed() returns by default"
    )
    pretrained: str | None = Field(
        None,
        description="torchvision VGG-16 (batch_norm false) or VGG-16-BN (true) state dict file "
        "loaded into the encoder at every fresh fit; needs width 1.0; null = from scratch",
    )
    freeze: str = Field(
        "none",
        description="encoder layers fit leaves unchanged (batch norm in eval mode): none, "
        "encoder, or up_to:LAYER (conv1_1 .. conv5_3)",
    )
    feature_cache_mb: int = Field(
        1024,
        ge=0,
        description="with freeze: MiB of frozen-layer outputs kept across fits, per cell and "
        "dihedral variant (0: recompute them every step)",
    )
    # -- self-supervised pretraining (novelmap_segmenter_fcn.selfsup) --------
    pretrain_objective: Literal["none", "contrastive", "masked"] = Field(
        "none",
        description="self-supervised objective that trains the encoder on unlabelled imagery "
        "before mission 1: none, contrastive (SimCLR) or masked (masked-patch reconstruction)",
    )
    pretrain_source: str = Field(
        "calibration",
        description="imagery to pretrain on: calibration (the calibration map's cells), "
        "survey_upper_bound (the survey's: an upper bound only, it does not exist before "
        "flying) or the path of an 8- or 16-bit PNG, JPEG or TIFF (cut into pretrain_tile px tiles)",
    )
    pretrain_steps: int = Field(300, ge=1, description="pretraining budget in optimiser steps")
    pretrain_batch_size: int = Field(
        32, ge=2, description="images per pretraining step (contrastive: pairs of views)"
    )
    pretrain_lr: float = Field(1e-3, gt=0, description="pretraining learning rate (Adam)")
    pretrain_temperature: float = Field(0.2, gt=0, description="contrastive: NT-Xent temperature")
    pretrain_mask_ratio: float = Field(
        0.5, gt=0, lt=1, description="masked: share of patches hidden from the encoder"
    )
    pretrain_mask_patch: int = Field(16, ge=1, description="masked: side of a hidden patch in px")
    pretrain_tile: int = Field(
        128, ge=32, description="a raster file source is cut into tiles of this many px"
    )
    pretrain_cache_dir: str | None = Field(
        "~/.cache/novelmap/pretrain",
        description="where pretrained encoders are kept, keyed by images, parameters and seed, "
        "so a matrix pays once; nothing is written elsewhere (null: no cache)",
    )
    # -- training -----------------------------------------------------------
    optimizer: Literal["adam", "sgd"] = Field("adam", description="optimiser")
    lr: float = Field(1e-3, gt=0, description="learning rate")
    momentum: float = Field(0.9, ge=0, lt=1, description="momentum (sgd only)")
    weight_decay: float = Field(1e-4, ge=0, description="L2 weight decay")
    epochs: int = Field(20, ge=1, description="maximum number of passes over the training share")
    max_steps: int | None = Field(
        None, ge=1, description="maximum number of optimiser steps (None: epochs decide)"
    )
    batch_size: int = Field(8, ge=1, description="cells per optimiser step")
    augment: bool = Field(True, description="random flips and 90-degree rotations of each cell")
    class_weights: Literal["none", "inverse_frequency", "sqrt_inverse_frequency"] = Field(
        "sqrt_inverse_frequency",
        description="cross-entropy class weights from the pool's label counts: none, "
        "inverse_frequency, or its square root (milder; keeps rare classes learnt)",
    )
    val_fraction: float = Field(
        0.1, ge=0, lt=1, description="share of the pool held out for early stopping (0: none)"
    )
    val_split: Literal["random", "by_class"] = Field(
        "by_class",
        description="how validation cells are drawn: random, or by_class (no class loses "
        "more than twice val_fraction of its pool pixels, so a rare class always trains)",
    )
    patience: int = Field(
        5, ge=1, description="epochs without a better validation loss before stopping"
    )
    warm_start: bool = Field(
        True, description="a new fit continues from the current weights (after mission 1)"
    )
    warm_start_epochs: int | None = Field(
        8, ge=1, description="maximum epochs of a warm-started fit (None: epochs)"
    )
    # -- runtime ------------------------------------------------------------
    threads: int | None = Field(
        None, ge=1, description="torch CPU threads during fit/predict (None: torch's default)"
    )
    device: DeviceName = Field(
        "auto", description="torch device for fit/predict: auto = cuda, else mps, else cpu"
    )
    predict_batch_size: int = Field(32, ge=1, description="cells per forward pass when predicting")

    @field_validator("freeze")
    @classmethod
    def _known_freeze(cls, value: str) -> str:
        freeze_boundary(value)  # its ValueError names what is expected
        return value

    @field_validator("pretrained")
    @classmethod
    def _existing_file(cls, value: str | None) -> str | None:
        if value is not None and not os.path.isfile(value):
            what = "is a directory" if os.path.isdir(value) else "does not exist"
            raise ValueError(f"pretrained weights file {value!r} {what}")
        return value

    @field_validator("pretrain_source")
    @classmethod
    def _known_source(cls, value: str) -> str:
        if value in PRETRAIN_SOURCES:
            return value
        if not os.path.isfile(os.path.expanduser(value)):
            raise ValueError(
                f"expected {' or '.join(PRETRAIN_SOURCES)} or the path of a raster file, "
                f"got {value!r} (no such file)"
            )
        return value

    @model_validator(mode="after")
    def _pretrain_not_with_pretrained(self) -> FCNParams:
        if self.pretrain_objective != "none" and self.pretrained is not None:
            raise ValueError(
                "pretrain_objective needs pretrained: null (self-supervised pretraining "
                "starts from the seed, not from VGG-16 weights)"
            )
        return self

    @model_validator(mode="after")
    def _pretrained_needs_full_width(self) -> FCNParams:
        if self.pretrained is not None and self.width != 1.0:
            raise ValueError(
                f"pretrained weights need width 1.0 (VGG-16's channels), got width {self.width}"
            )
        return self
