"""FCN-8s on a VGG-16-style encoder, in plain torch (torchvision is not a dependency).

The encoder is the 13 convolutions of VGG-16 in five blocks (``conv1_1`` ..
``conv5_3``, 3x3, padding 1, each followed by ReLU, optionally with batch norm
between the convolution and the ReLU) and a 2x2 max-pool after each block
(``pool1`` .. ``pool5``). ``width`` scales every channel count, so ``width=1``
is VGG-16's 64-128-256-512-512 and ``width=0.125`` is 8-16-32-64-64.

The head follows Long, Shelhamer and Darrell (2015): ``fc6``/``fc7`` as
convolutions with dropout (no batch norm, as in VGG-16-BN's classifier), a
class score layer on them and 1x1 score layers on ``pool4`` and ``pool3``;
the stride-32 scores are upsampled 2x and added to the
pool4 scores, upsampled 2x again and added to the pool3 scores, then upsampled
8x to the input size. Two deviations, both because the cells are small:
``fc6`` is a 3x3 convolution instead of 7x7 (``pool5`` of a 128 px cell is
only 4x4) with ``4096 * width`` channels, and the input is padded to a
multiple of 32 instead of FCN's 100 px padding and crop, so every upsampling
step has an exact size.

Named outputs (``LAYER_NAMES``) are the post-ReLU activations of the
convolutions and the outputs of the pools; ``forward`` returns any of them
alongside the logits, so one pass yields both.

Weights are created on the ``meta`` device and initialised from a
``torch.Generator`` by ``init_weights``: building a network never touches
torch's global random state.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import nn

#: Convolutions per block and VGG-16's channel count of each block.
VGG16_BLOCKS: tuple[tuple[int, int], ...] = ((2, 64), (2, 128), (3, 256), (3, 512), (3, 512))
#: VGG-16's fully connected width, used as the channel count of fc6 and fc7.
VGG16_FC = 4096
#: Total stride of the encoder; inputs are padded to a multiple of it.
OUTPUT_STRIDE = 32


def _layer_table() -> dict[str, int]:
    strides: dict[str, int] = {}
    stride = 1
    for block, (n_convs, _) in enumerate(VGG16_BLOCKS, start=1):
        for i in range(1, n_convs + 1):
            strides[f"conv{block}_{i}"] = stride
        stride *= 2
        strides[f"pool{block}"] = stride
    return strides


#: Stride of every named layer with respect to the input, in forward order.
LAYER_STRIDES: dict[str, int] = _layer_table()
LAYER_NAMES: tuple[str, ...] = tuple(LAYER_STRIDES)


def scaled_channels(channels: int, width: float) -> int:
    """``channels * width`` rounded, at least 1."""
    return max(1, round(channels * width))


def bilinear_kernel(channels: int, kernel_size: int) -> torch.Tensor:
    """Weights ``(channels, channels, k, k)`` that make a transposed convolution
    with stride ``k // 2`` bilinear interpolation, channel by channel (FCN's
    ``upsample_filt``)."""
    factor = (kernel_size + 1) // 2
    center = factor - 1 if kernel_size % 2 == 1 else factor - 0.5
    taps = 1 - (torch.arange(kernel_size, dtype=torch.float32) - center).abs() / factor
    kernel = taps[:, None] * taps[None, :]
    weight = torch.zeros(channels, channels, kernel_size, kernel_size)
    weight[range(channels), range(channels)] = kernel
    return weight


class GeneratorDropout(nn.Module):
    """Element-wise dropout whose mask is drawn from ``self.generator``.

    ``nn.Dropout`` draws from torch's global generator; the segmenter sets
    ``generator`` before training so that a seed fixes every mask. Without a
    generator (or in eval mode, or with ``p == 0``) it is the identity.
    """

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.p = p
        self.generator: torch.Generator | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if self.generator is None:
            raise RuntimeError("GeneratorDropout in training mode needs a generator")
        keep = torch.rand(x.shape, generator=self.generator, device=x.device) >= self.p
        return x * keep / (1.0 - self.p)

    def extra_repr(self) -> str:
        return f"p={self.p}"


class ConvUnit(nn.Module):
    """3x3 convolution, optional batch norm, ReLU (post-ReLU output)."""

    def __init__(self, in_channels: int, out_channels: int, batch_norm: bool) -> None:
        super().__init__()
        # With batch norm the bias is redundant (BN's shift takes its role).
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=not batch_norm)
        self.norm = nn.BatchNorm2d(out_channels) if batch_norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.norm(self.conv(x)))


class Upsample(nn.Module):
    """Upsampling of class scores by an integer factor: learned (transposed
    convolution, initialised to bilinear interpolation) or fixed bilinear."""

    def __init__(self, channels: int, factor: int, learned: bool) -> None:
        super().__init__()
        self.channels = channels
        self.factor = factor
        # kernel 2f, stride f, padding f/2 gives exactly f times the input size.
        self.deconv = (
            nn.ConvTranspose2d(channels, channels, 2 * factor, factor, factor // 2, bias=False)
            if learned
            else None
        )

    def reset_bilinear(self) -> None:
        if self.deconv is not None:
            with torch.no_grad():
                self.deconv.weight.copy_(bilinear_kernel(self.channels, 2 * self.factor))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.deconv is not None:
            return self.deconv(x)
        return F.interpolate(x, scale_factor=self.factor, mode="bilinear", align_corners=False)


class FCN8s(nn.Module):
    """FCN-8s with a VGG-16-style encoder; see the module docstring.

    ``forward(x, features=())`` takes ``(N, C, H, W)`` with ``H`` and ``W``
    multiples of 32 and returns the logits ``(N, K, H, W)`` and a dict with
    the requested named layers. Create it with ``build_fcn8s`` (initialised
    from a generator) or ``empty_fcn8s`` (to load a state dict into).
    """

    def __init__(
        self,
        in_channels: int,
        n_classes: int,
        *,
        width: float = 1.0,
        batch_norm: bool = True,
        dropout: float = 0.5,
        upsampling: str = "learned",
    ) -> None:
        super().__init__()
        if upsampling not in ("learned", "bilinear"):
            raise ValueError(f"upsampling must be 'learned' or 'bilinear', got {upsampling!r}")
        self.in_channels = in_channels
        self.n_classes = n_classes
        self.stages = nn.ModuleDict()
        channels = in_channels
        for block, (n_convs, base) in enumerate(VGG16_BLOCKS, start=1):
            out = scaled_channels(base, width)
            for i in range(1, n_convs + 1):
                self.stages[f"conv{block}_{i}"] = ConvUnit(channels, out, batch_norm)
                channels = out
            self.stages[f"pool{block}"] = nn.MaxPool2d(2, 2)
        pool3_channels = scaled_channels(VGG16_BLOCKS[2][1], width)
        pool4_channels = scaled_channels(VGG16_BLOCKS[3][1], width)
        fc = scaled_channels(VGG16_FC, width)
        # No batch norm in fc6/fc7, as in VGG-16-BN's classifier: dropout regularises
        # them, and pool5 of a 32 px tile is 1x1, which a batch of one cannot normalise.
        self.fc6 = ConvUnit(channels, fc, batch_norm=False)
        self.drop6 = GeneratorDropout(dropout)
        self.fc7 = nn.Conv2d(fc, fc, 1)
        self.drop7 = GeneratorDropout(dropout)
        self.score_fr = nn.Conv2d(fc, n_classes, 1)
        self.score_pool4 = nn.Conv2d(pool4_channels, n_classes, 1)
        self.score_pool3 = nn.Conv2d(pool3_channels, n_classes, 1)
        learned = upsampling == "learned"
        self.up2_fr = Upsample(n_classes, 2, learned)
        self.up2_pool4 = Upsample(n_classes, 2, learned)
        self.up8 = Upsample(n_classes, 8, learned)

    @property
    def dropouts(self) -> list[GeneratorDropout]:
        return [self.drop6, self.drop7]

    def set_generator(self, generator: torch.Generator | None) -> None:
        """Hand the training generator to the dropout layers."""
        for d in self.dropouts:
            d.generator = generator

    @torch.no_grad()
    def init_weights(self, generator: torch.Generator) -> None:
        """Initialise every parameter and buffer (also after ``to_empty``).

        Convolutions: Kaiming normal (fan out, ReLU), zero bias, as VGG in
        torchvision. The three score layers start at zero, as in FCN: the
        untrained net predicts the uniform distribution (loss ``ln K``)
        instead of confident noise, and the pool3/pool4 skips start silent
        and learn how much finer detail to add. Upsampling starts as
        bilinear interpolation.
        """
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(
                    module.weight, mode="fan_out", nonlinearity="relu", generator=generator
                )
                if module.bias is not None:
                    module.bias.zero_()
            elif isinstance(module, nn.BatchNorm2d):
                module.reset_running_stats()
                module.weight.fill_(1.0)
                module.bias.zero_()
            elif isinstance(module, Upsample):
                module.reset_bilinear()
        for score in (self.score_fr, self.score_pool4, self.score_pool3):
            score.weight.zero_()

    def forward(
        self, x: torch.Tensor, features: Iterable[str] = ()
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        wanted = set(features)
        unknown = wanted.difference(self.stages)
        if unknown:
            raise KeyError(f"unknown layers {sorted(unknown)}; known: {', '.join(LAYER_NAMES)}")
        if x.shape[-2] % OUTPUT_STRIDE or x.shape[-1] % OUTPUT_STRIDE:
            raise ValueError(f"input size {tuple(x.shape[-2:])} is not a multiple of 32")
        out: dict[str, torch.Tensor] = {}
        for name, stage in self.stages.items():
            x = stage(x)
            if name in wanted:
                out[name] = x
            if name == "pool3":
                pool3 = x
            elif name == "pool4":
                pool4 = x
        x = self.drop6(self.fc6(x))
        x = self.drop7(F.relu(self.fc7(x)))
        scores = self.up2_fr(self.score_fr(x)) + self.score_pool4(pool4)
        scores = self.up2_pool4(scores) + self.score_pool3(pool3)
        return self.up8(scores), out

    def encode(self, x: torch.Tensor, layer: str) -> torch.Tensor:
        """The named layer's activations, stopping the forward pass there."""
        if layer not in self.stages:
            raise KeyError(f"unknown layer {layer!r}; known: {', '.join(LAYER_NAMES)}")
        for name, stage in self.stages.items():
            x = stage(x)
            if name == layer:
                return x
        raise AssertionError("unreachable")


def empty_fcn8s(
    in_channels: int,
    n_classes: int,
    *,
    width: float = 1.0,
    batch_norm: bool = True,
    dropout: float = 0.5,
    upsampling: str = "learned",
) -> FCN8s:
    """An FCN-8s on the CPU with uninitialised memory, for ``load_state_dict``.

    Built on the ``meta`` device first, so no initialiser runs (and none
    draws from torch's global generator).
    """
    with torch.device("meta"):
        net = FCN8s(
            in_channels,
            n_classes,
            width=width,
            batch_norm=batch_norm,
            dropout=dropout,
            upsampling=upsampling,
        )
    return net.to_empty(device="cpu")


def build_fcn8s(in_channels: int, n_classes: int, generator: torch.Generator, **options) -> FCN8s:
    """An initialised FCN-8s on the CPU, its weights drawn from ``generator`` only.

    ``options`` are ``FCN8s``'s keyword arguments (width, batch_norm, ...).
    """
    net = empty_fcn8s(in_channels, n_classes, **options)
    net.init_weights(generator)
    return net
