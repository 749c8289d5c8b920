"""Noise fields for the synthetic terrain.

Every field is float32, zero mean and about unit standard deviation, so that
callers choose amplitudes in the units they care about (pixels, height,
brightness). All randomness comes from the ``numpy.random.Generator`` passed
in; OpenCV only interpolates and blurs, which is deterministic.
"""

from __future__ import annotations

import cv2
import numpy as np


def _unit_std(field: np.ndarray) -> np.ndarray:
    """Scale to unit standard deviation, estimated on a strided subsample (cheap
    and deterministic; the fields are stationary so a subsample is enough)."""
    stride = max(1, int(np.sqrt(field.size / 50_000)))
    sample = field[::stride, ::stride]
    std = float(sample.std())
    if std > 0:
        field *= np.float32(1.0 / std)
    return field


def _white(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Zero-mean white noise with unit variance. Uniform rather than Gaussian:
    it is twice as fast to draw, and after any blur or interpolation the sum
    of neighbours is Gaussian-looking anyway."""
    noise = rng.random(shape, dtype=np.float32)
    noise -= np.float32(0.5)
    noise *= np.float32(np.sqrt(12.0))
    return noise


#: Above this feature size the noise is built at a reduced resolution and
#: upsampled bilinearly: the field is smooth at that scale, and a full-size
#: bicubic pass would cost as much as the rest of a small texture.
_REDUCE_ABOVE = 16.0


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale: float) -> np.ndarray:
    """Value noise whose blobs are about ``scale`` px across.

    White noise on a lattice with ``scale`` px spacing, upsampled bicubically.
    For ``scale`` below 2 px the lattice would be finer than the pixels, so
    blurred white noise (``grain``) is returned instead.
    """
    h, w = shape
    if scale < 2.0:
        return grain(rng, shape, sigma=max(scale / 2.0, 0.5))
    if scale > _REDUCE_ABOVE:
        factor = int(scale // 8)
        small = smooth_noise(rng, (-(-h // factor), -(-w // factor)), scale / factor)
        return _unit_std(cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR))
    # The lattice spans the map plus one node; resizing straight to the map
    # size avoids cropping (and copying) a larger array. The cubic kernel
    # clamps at the map edge, which flattens the outermost ~scale px a little.
    gh, gw = int(np.ceil(h / scale)) + 1, int(np.ceil(w / scale)) + 1
    lattice = _white(rng, (gh, gw))
    return _unit_std(cv2.resize(lattice, (w, h), interpolation=cv2.INTER_CUBIC))


def fractal_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    scale: float,
    octaves: int = 4,
    persistence: float = 0.5,
) -> np.ndarray:
    """Sum of ``octaves`` smooth noises at ``scale``, ``scale / 2``, ... with
    amplitudes ``1, persistence, persistence**2, ...`` (fBm): large landforms
    with ever smaller detail on top."""
    total = np.zeros(shape, np.float32)
    amplitude = 1.0
    for octave in range(octaves):
        total += np.float32(amplitude) * smooth_noise(rng, shape, scale / 2**octave)
        amplitude *= persistence
    return _unit_std(total)


def grain(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """White noise blurred with a Gaussian of ``sigma`` px: pixel-scale texture.

    The kernel is cut at about 2.5 sigma (3 x 3 for sigma < 0.8), which is
    where a Gaussian has nothing left worth paying for.
    """
    field = _white(rng, shape)
    if sigma > 0:
        k = 2 * int(np.ceil(2.5 * sigma)) + 1 if sigma >= 0.8 else 3
        field = cv2.GaussianBlur(field, (k, k), sigmaX=sigma, borderType=cv2.BORDER_REFLECT)
    return _unit_std(field)


def upsample(field: np.ndarray, shape: tuple[int, int], step: int) -> np.ndarray:
    """Bilinear upsampling of a coarse field sampled every ``step`` px to ``shape``.

    Coarse cell ``(i, j)`` covers the pixels ``[i * step, (i + 1) * step)``.
    """
    ch, cw = field.shape
    up = cv2.resize(
        field.astype(np.float32), (cw * step, ch * step), interpolation=cv2.INTER_LINEAR
    )
    return np.ascontiguousarray(up[: shape[0], : shape[1]])


def oriented_waves(
    rng: np.random.Generator,
    shape: tuple[int, int],
    wavelength: float,
    angle: float,
    warp: float,
) -> np.ndarray:
    """A sinusoid of ``wavelength`` px travelling at ``angle`` (radians),
    its phase warped by smooth noise of ``warp`` radians so that the crests
    bend and break up like ripples in sand or wind waves on water."""
    h, w = shape
    # Broadcast row and column terms: the same float32 sums as full index grids.
    xx = np.arange(w, dtype=np.float32)[None, :] * np.float32(np.cos(angle))
    yy = np.arange(h, dtype=np.float32)[:, None] * np.float32(np.sin(angle))
    phase = xx + yy
    phase *= np.float32(2 * np.pi / wavelength)
    phase += np.float32(warp) * smooth_noise(rng, shape, scale=4 * wavelength)
    phase += np.float32(rng.uniform(0, 2 * np.pi))
    return np.sin(phase).astype(np.float32) * np.float32(np.sqrt(2.0))


def skipped(rng: np.random.Generator, n: int) -> np.random.Generator:
    """A copy of ``rng`` positioned as if it had drawn ``n`` float32 values.

    Lets a strip draw its share of a whole-map ``rng.random(dtype=np.float32)``
    pass without drawing the rows before it. PCG64 makes a float32 from 32 of
    the 64 bits of each step and keeps the other half for the next value.
    """
    bits = rng.bit_generator
    if not isinstance(bits, np.random.PCG64 | np.random.PCG64DXSM):
        raise TypeError(f"skipped() needs a PCG64 generator, got {type(bits).__name__}")
    state = bits.state
    if n and state["has_uint32"]:  # the kept half serves the first value
        n -= 1
        state["has_uint32"] = 0
    copy = type(bits)(0)  # its state is replaced below
    copy.state = state
    if n // 2:
        copy.advance(n // 2)  # (advance also forgets any kept half)
    out = np.random.Generator(copy)
    if n % 2:
        out.random(1, dtype=np.float32)
    return out
