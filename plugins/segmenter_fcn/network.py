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

Two splits of the forward pass serve the segmenter: ``forward_front`` /
``forward_back`` run the stages up to a freeze boundary and the rest (a
frozen front's output can then be cached), and ``forward_samples`` runs the
deterministic part once and fc7 onwards once per pair of dropout masks
(Monte-Carlo dropout at scoring time).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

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
#: The encoder's stages in forward order (the keys of ``FCN8s.stages``).
STAGE_NAMES: tuple[str, ...] = LAYER_NAMES
#: The 13 convolutions, ``conv1_1`` .. ``conv5_3``.
CONV_NAMES: tuple[str, ...] = tuple(n for n in LAYER_NAMES if n.startswith("conv"))
#: Encoder outputs the head's skip connections read.
SKIP_LAYERS: frozenset[str] = frozenset({"pool3", "pool4"})


def freeze_boundary(freeze: str) -> str | None:
    """The last encoder stage a ``freeze`` setting keeps fixed, or ``None``.

    ``"none"`` freezes nothing; ``"encoder"`` all 13 convolutions;
    ``"up_to:LAYER"`` ``conv1_1`` through the convolution ``LAYER``. The
    parameter-free max-pool right after the last frozen convolution belongs
    to the frozen part too (``up_to:conv3_3`` ends at ``pool3``), so that a
    cache of its output holds a quarter of the values. ``ValueError`` on any
    other setting.
    """
    if freeze == "none":
        return None
    if freeze == "encoder":
        layer = CONV_NAMES[-1]
    elif freeze.startswith("up_to:") and freeze[len("up_to:") :] in CONV_NAMES:
        layer = freeze[len("up_to:") :]
    else:
        raise ValueError(
            f"expected 'none', 'encoder' or 'up_to:LAYER' with LAYER one of "
            f"{', '.join(CONV_NAMES)}, got {freeze!r}"
        )
    following = STAGE_NAMES.index(layer) + 1
    if following < len(STAGE_NAMES) and STAGE_NAMES[following].startswith("pool"):
        return STAGE_NAMES[following]
    return layer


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
        # Drawn where the generator lives (the CPU's), so a seed gives the same
        # masks on every device; moved to the activations' device if that differs.
        keep = torch.rand(x.shape, generator=self.generator, device=self.generator.device)
        keep = (keep >= self.p).to(x.device)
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
        carried = self._run_stages({"x": x}, STAGE_NAMES, wanted, out)
        return self._head(carried["x"], carried["pool3"], carried["pool4"]), out

    def _run_stages(
        self,
        carried: dict[str, torch.Tensor],
        names: Iterable[str],
        wanted: set[str] = frozenset(),
        out: dict[str, torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Run the stages ``names`` (consecutive, in order) on ``carried["x"]``.

        Returns ``carried`` with ``x`` replaced by the last stage's output and
        ``pool3``/``pool4`` added once they are computed (the skips need
        them); layers in ``wanted`` are also put into ``out``.
        """
        carried = dict(carried)
        x = carried["x"]
        for name in names:
            x = self.stages[name](x)
            if out is not None and name in wanted:
                out[name] = x
            if name in SKIP_LAYERS:
                carried[name] = x
        carried["x"] = x
        return carried

    def _head(self, x: torch.Tensor, pool3: torch.Tensor, pool4: torch.Tensor) -> torch.Tensor:
        """fc6, fc7 (with their dropout) and the three score layers, upsampled to the input."""
        x = self.drop6(self.fc6(x))
        x = self.drop7(F.relu(self.fc7(x)))
        scores = self.up2_fr(self.score_fr(x)) + self.score_pool4(pool4)
        scores = self.up2_pool4(scores) + self.score_pool3(pool3)
        return self.up8(scores)

    # -- a frozen front part ------------------------------------------------
    def frozen_modules(self, boundary: str | None) -> list[nn.Module]:
        """The stages up to and including ``boundary`` (none for ``None``)."""
        if boundary is None:
            return []
        return [self.stages[n] for n in STAGE_NAMES[: STAGE_NAMES.index(boundary) + 1]]

    def forward_front(self, x: torch.Tensor, boundary: str) -> dict[str, torch.Tensor]:
        """The stages up to and including ``boundary``: ``{"x": output}``, plus
        ``pool3``/``pool4`` where they lie inside. ``forward_back`` continues."""
        return self._run_stages({"x": x}, STAGE_NAMES[: STAGE_NAMES.index(boundary) + 1])

    def forward_back(self, carried: dict[str, torch.Tensor], boundary: str) -> torch.Tensor:
        """The logits from ``forward_front``'s output: the stages after
        ``boundary`` and the head. ``forward_back(forward_front(x, b), b)`` is
        ``forward(x)[0]``."""
        carried = self._run_stages(carried, STAGE_NAMES[STAGE_NAMES.index(boundary) + 1 :])
        return self._head(carried["x"], carried["pool3"], carried["pool4"])

    # -- Monte-Carlo dropout ------------------------------------------------
    def dropout_masks(
        self, samples: int, shape: tuple[int, ...], generator: torch.Generator
    ) -> list[tuple[torch.Tensor | None, torch.Tensor | None]]:
        """``samples`` pairs of boolean keep masks ``(1, *shape)`` for drop6 and
        drop7 (``None`` where ``p == 0``), drawn from ``generator`` in the order
        sample 1 drop6, sample 1 drop7, sample 2 drop6, ... ``shape`` is
        fc6's output ``(C, h, w)``; fc7's is the same."""
        masks = []
        for _ in range(samples):
            pair = []
            for drop in self.dropouts:
                if drop.p == 0.0:
                    pair.append(None)
                    continue
                keep = torch.rand((1, *shape), generator=generator, device=generator.device)
                pair.append(keep >= drop.p)
            masks.append(tuple(pair))
        return masks

    def forward_samples(
        self, x: torch.Tensor, masks: list[tuple[torch.Tensor | None, torch.Tensor | None]]
    ) -> Iterator[torch.Tensor]:
        """Logits ``(N, K, H, W)`` of ``x``, once per mask pair of ``dropout_masks``.

        Everything before drop6 (the encoder, fc6, and the pool3/pool4 score
        skips) does not depend on the masks and runs once; only fc7 on, per
        sample. Call it in eval mode: batch norm then uses its running
        statistics, and the masks are the only randomness. The masks, broadcast
        over the batch, are the same thinned network for every image, so an
        image's logits do not depend on the batch it is in.
        """
        carried = self._run_stages({"x": x}, STAGE_NAMES)
        h6 = self.fc6(carried["x"])
        skip4 = self.score_pool4(carried["pool4"])
        skip3 = self.score_pool3(carried["pool3"])
        p6, p7 = self.drop6.p, self.drop7.p
        for m6, m7 in masks:
            # As GeneratorDropout applies them: x * keep / (1 - p).
            h = h6 if m6 is None else h6 * m6.to(h6.device) / (1.0 - p6)
            h = F.relu(self.fc7(h))
            if m7 is not None:
                h = h * m7.to(h.device) / (1.0 - p7)
            scores = self.up2_fr(self.score_fr(h)) + skip4
            scores = self.up2_pool4(scores) + skip3
            yield self.up8(scores)

    def encode(self, x: torch.Tensor, layer: str) -> torch.Tensor:
        """The named layer's activations, stopping the forward pass there."""
        if layer not in self.stages:
            raise KeyError(f"unknown layer {layer!r}; known: {', '.join(LAYER_NAMES)}")
        for name, stage in self.stages.items():
            x = stage(x)
            if name == layer:
                return x
        raise AssertionError("unreachable")


def empty_fcn8s(in_channels: int, n_classes: int, **options) -> FCN8s:
    """An FCN-8s on the CPU with uninitialised memory, for ``load_state_dict``.

    ``options`` are ``FCN8s``'s keyword arguments (width, batch_norm, ...).
    Built on the ``meta`` device first, so no initialiser runs (and none draws
    from torch's global generator).
    """
    with torch.device("meta"):
        net = FCN8s(in_channels, n_classes, **options)
    return net.to_empty(device="cpu")


def build_fcn8s(in_channels: int, n_classes: int, generator: torch.Generator, **options) -> FCN8s:
    """An initialised FCN-8s on the CPU, its weights drawn from ``generator`` only.

    ``options`` are ``FCN8s``'s keyword arguments (width, batch_norm, ...).
    """
    net = empty_fcn8s(in_channels, n_classes, **options)
    net.init_weights(generator)
    return net
