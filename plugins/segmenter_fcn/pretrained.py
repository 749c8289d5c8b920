"""ImageNet-pretrained VGG-16 weights from a file, mapped onto the FCN's encoder by hand.

torchvision is not a dependency, so its layout is spelt out here. A VGG-16
state dict names the layers of ``vgg.features`` (an ``nn.Sequential``) by
position: ``features.N.weight`` and ``features.N.bias`` for a convolution,
and for VGG-16-BN also ``features.N.{weight,bias,running_mean,running_var}``
(and, from newer torch, ``num_batches_tracked``) for the batch norm at
``N + 1``. The convolutions sit at

* VGG-16 (``vgg16-397923af.pth``): 0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28
  (each followed by a ReLU, a max-pool after each block);
* VGG-16-BN (``vgg16_bn-6c64b313.pth``): 0, 3, 7, 10, 14, 17, 20, 24, 27, 30,
  34, 37, 40 (convolution, batch norm, ReLU; a max-pool after each block),

for ``conv1_1`` .. ``conv5_3`` in order.

Rules:

* The network needs ``width`` 1.0 (VGG-16's channels) and the file's kind
  must match ``batch_norm``: VGG-16-BN for ``batch_norm: true``, VGG-16 for
  ``false``.
* VGG-16-BN's convolutions have a bias, the FCN's (followed by batch norm)
  do not: the bias is folded into the running mean (``running_mean - bias``),
  which gives exactly the same output in eval mode, and in training mode the
  batch statistics cancel any bias anyway.
* ``classifier.*`` keys (VGG's fully connected layers) are accepted and
  ignored: VGG's fc6 is a 7x7 window over ``pool5`` of a 224 px image, the
  FCN's a 3x3 convolution (``pool5`` of a 128 px cell is 4x4), so fc6 cannot
  be taken over, and fc7 without its input fc6 would be meaningless. The
  head (fc6, fc7, the score and upsampling layers) always starts from the
  seed's initialisation.
* Bands: the first three are taken to be red, green and blue, the order
  ImageNet's networks were trained on. With more bands, each extra band's
  ``conv1_1`` filter is the mean of the three RGB filters; with fewer, the
  first ones are kept (1 band: the red filter; 2: red and green).
* Every other difference (a missing key, a tensor of another shape, a key
  that is neither ``features.N`` of the layout nor ``classifier.*``) is one
  line naming the key and both shapes, all of them in one ``UserError``.

The file is read with ``torch.load(weights_only=True)``, so it cannot run
code; anything but a dict of tensors is one line in novelmap's words.
"""

from __future__ import annotations

import os
import pickle
import warnings
import zipfile

import torch

from novelmap.api import UserError
from novelmap_segmenter_fcn.network import CONV_NAMES, FCN8s

#: ``features`` index of each convolution in torchvision's ``vgg16``.
VGG16_CONV_INDICES: tuple[int, ...] = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
#: ``features`` index of each convolution in torchvision's ``vgg16_bn`` (its batch norm is at +1).
VGG16_BN_CONV_INDICES: tuple[int, ...] = (0, 3, 7, 10, 14, 17, 20, 24, 27, 30, 34, 37, 40)
#: Bands the pretrained first convolution was trained on (red, green, blue).
RGB = 3
#: At most this many mismatch lines; the rest are counted in one more line.
MAX_MISMATCH_LINES = 20
_BN_BUFFERS = ("weight", "bias", "running_mean", "running_var")


def read_head(path: str, what: str, fault) -> bytes:
    """The first 4 bytes of ``path``; a missing, unreadable or empty file is one
    ``UserError`` line (``fault(path, reason)`` for what is not ``what`` at all)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except FileNotFoundError:
        raise UserError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise fault(path, "it is a directory") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if not head:
        raise fault(path, "the file is empty")
    return head


def _not_a_state_dict(path: str, reason: str) -> UserError:
    return UserError(f"{path}: not a VGG-16 state dict ({reason})")


def read_state_dict(path: str) -> dict[str, torch.Tensor]:
    """The tensors of a VGG-16 state dict file, read with ``weights_only=True``.

    Both of torch's formats load (the zip archive, and the older one
    torchvision's own files use). Everything that is not a dict of tensors
    is a one-line ``UserError``; torch's messages are not passed on.
    """
    path = os.fspath(path)
    head = read_head(path, "pretrained weights", _not_a_state_dict)
    is_zip = head == b"PK\x03\x04"
    if is_zip and not zipfile.is_zipfile(path):
        raise _not_a_state_dict(path, "truncated or damaged zip archive")
    if not is_zip and head[:1] != b"\x80":  # torch's older format starts with a pickle
        raise _not_a_state_dict(path, "not a file torch.save wrote")
    reason = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # mmap keeps the classifier's 120 M weights, which are ignored, off the heap.
            payload = torch.load(path, map_location="cpu", weights_only=True, mmap=is_zip)
    except pickle.UnpicklingError as exc:
        if "unsupported global" in str(exc).lower():
            reason = "it holds Python objects other than tensors and plain values"
        else:  # a pickle, but not one torch.save wrote
            reason = "not a file torch.save wrote"
    except (EOFError, zipfile.BadZipFile):
        reason = "truncated or damaged file"
    except OSError as exc:
        reason = f"cannot read it: {exc.strerror or type(exc).__name__}"
    except Exception as exc:  # whatever else torch's reader trips over
        # A pickle that is not torch's (no magic number, no storages) ends here too.
        reason = f"torch cannot read it ({type(exc).__name__})" if is_zip else None
        reason = reason or "not a file torch.save wrote"
    if reason is not None:
        raise _not_a_state_dict(path, reason)
    if not isinstance(payload, dict):
        raise _not_a_state_dict(path, f"it holds a {type(payload).__name__}, not a dict")
    for key, value in payload.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise _not_a_state_dict(
                path, f"entry {str(key)[:60]!r} is a {type(value).__name__}, not a tensor"
            )
    if not any(k.startswith("features.") for k in payload):
        example = next(iter(payload), None)
        found = f"e.g. {example!r}" if example else "it is empty"
        raise _not_a_state_dict(path, f"no features.N keys; {found}")
    return payload


def is_batch_norm_layout(state: dict[str, torch.Tensor]) -> bool:
    """Whether a VGG state dict is VGG-16-BN's (it has batch norm running statistics)."""
    return any(k.startswith("features.") and k.endswith(".running_mean") for k in state)


def _shape(t: torch.Tensor | None) -> str:
    return "missing" if t is None else str(tuple(t.shape))


def adapt_first_filters(weight: torch.Tensor, bands: int) -> torch.Tensor:
    """``conv1_1``'s RGB filters ``(out, 3, k, k)`` for ``bands`` input bands (module rules)."""
    if bands <= weight.shape[1]:
        return weight[:, :bands].clone()
    mean = weight.mean(dim=1, keepdim=True)
    extra = mean.expand(-1, bands - weight.shape[1], -1, -1)
    return torch.cat([weight, extra], dim=1)


def map_encoder(state: dict[str, torch.Tensor], net: FCN8s, path: str) -> dict[str, torch.Tensor]:
    """The encoder entries of ``net.state_dict()`` from a VGG-16(-BN) state dict.

    Returns float32 CPU tensors keyed like ``net.state_dict()``; a
    ``UserError`` with one line per mismatch otherwise (module rules).
    """
    batch_norm = isinstance(net.stages[CONV_NAMES[0]].norm, torch.nn.BatchNorm2d)
    file_bn = is_batch_norm_layout(state)
    if file_bn != batch_norm:
        kind, need = ("VGG-16-BN", "true") if file_bn else ("VGG-16 (without batch norm)", "false")
        raise UserError(f"{path}: a {kind} state dict; it needs the fcn's batch_norm: {need}")
    indices = VGG16_BN_CONV_INDICES if batch_norm else VGG16_CONV_INDICES
    target = net.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    used: set[str] = set()
    lines: list[str] = []

    def take(key: str, want: tuple[int, ...], layer: str) -> torch.Tensor | None:
        got = state.get(key)
        if got is not None:
            used.add(key)  # named once: as a mismatch here, never again as unexpected
        if got is None or tuple(got.shape) != want:
            lines.append(f"{path}: {key} is {_shape(got)}, {layer} needs {want}")
            return None
        return got.detach().to(torch.float32)

    for layer, index in zip(CONV_NAMES, indices, strict=True):
        conv = f"stages.{layer}.conv"
        want_w = tuple(target[f"{conv}.weight"].shape)
        file_w = f"features.{index}.weight"
        first = layer == CONV_NAMES[0]
        # conv1_1 may have another band count: compare the file against RGB.
        expect_w = (want_w[0], RGB, *want_w[2:]) if first else want_w
        w = take(file_w, expect_w, layer)
        if w is not None:
            mapped[f"{conv}.weight"] = adapt_first_filters(w, want_w[1]) if first else w.clone()
        bias = take(f"features.{index}.bias", (want_w[0],), layer)
        if not batch_norm:
            if bias is not None:
                mapped[f"{conv}.bias"] = bias.clone()
            continue
        norm = f"stages.{layer}.norm"
        for name in _BN_BUFFERS:
            value = take(f"features.{index + 1}.{name}", (want_w[0],), layer)
            if value is None:
                continue
            if name == "running_mean" and bias is not None:
                value = value - bias  # the conv bias, folded into the normalisation
            mapped[f"{norm}.{name}"] = value.clone()
        tracked = state.get(f"features.{index + 1}.num_batches_tracked")
        if tracked is not None:
            used.add(f"features.{index + 1}.num_batches_tracked")
            if tracked.numel() == 1:
                mapped[f"{norm}.num_batches_tracked"] = tracked.reshape(()).to(torch.int64).clone()
            else:
                lines.append(
                    f"{path}: features.{index + 1}.num_batches_tracked is {_shape(tracked)}, "
                    f"{layer} needs ()"
                )
    for key, value in state.items():
        if key in used or key.startswith("classifier."):
            continue
        lines.append(f"{path}: {key} {_shape(value)} has no place in the fcn's encoder")
    if lines:
        if len(lines) > MAX_MISMATCH_LINES:
            rest = len(lines) - MAX_MISMATCH_LINES + 1
            lines = [*lines[: MAX_MISMATCH_LINES - 1], f"{path}: and {rest} more mismatches"]
        raise UserError(*lines)
    return mapped


def load_into(net: FCN8s, mapped: dict[str, torch.Tensor]) -> None:
    """Copy ``map_encoder``'s tensors into ``net`` (on whatever device it is)."""
    target = net.state_dict()
    with torch.no_grad():
        for key, value in mapped.items():
            target[key].copy_(value)
