"""Bodies the planner service decodes: images and labels as .npy, PNG, TIFF and .npz."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
import tifffile

from novelmap.serve.codec import (
    check_labels,
    decode_array,
    decode_image,
    decode_label_bundle,
    npy_bytes,
    npz_bytes,
)
from novelmap.serve.errors import ApiError


def _png(array: np.ndarray) -> bytes:
    if array.ndim == 3:  # OpenCV writes BGR(A)
        array = array[..., [2, 1, 0, 3][: array.shape[2]]]
    ok, data = cv2.imencode(".png", array)
    assert ok
    return data.tobytes()


def test_npy_float_images_arrive_bit_for_bit():
    image = np.random.default_rng(0).random((8, 8, 4), dtype=np.float32)
    assert np.array_equal(decode_image(npy_bytes(image), (8, 8, 4)), image)
    # float64 is accepted and cast; 8-bit integers are scaled like the worlds scale them
    assert decode_image(npy_bytes(image.astype(np.float64)), (8, 8, 4)).dtype == np.float32
    grey = np.full((8, 8), 255, np.uint8)
    assert decode_image(npy_bytes(grey), (8, 8, 1)).max() == 1.0


def test_png_bands_keep_their_order_and_16_bits_their_scale():
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 255, 51  # red, and a fourth band (NIR)
    image = decode_image(_png(rgba), (4, 4, 4))
    assert image[0, 0].tolist() == pytest.approx([1.0, 0.0, 0.0, 0.2])
    deep = np.full((4, 4), 65535, np.uint16)
    assert decode_image(_png(deep), (4, 4, 1)).min() == 1.0


def test_a_planar_tiff_is_turned_bands_last():
    planar = np.random.default_rng(1).random((6, 8, 8), dtype=np.float32)
    buffer = io.BytesIO()
    tifffile.imwrite(buffer, planar)
    image = decode_image(buffer.getvalue(), (8, 8, 6))
    assert np.array_equal(image, np.moveaxis(planar, 0, -1))


def test_what_does_not_decode_is_refused():
    with pytest.raises(ApiError) as info:
        decode_array(b"\x89PNG\r\n\x1a\nbroken", "image")
    assert info.value.status == 400
    objects = io.BytesIO()
    np.save(objects, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ApiError, match="not a readable .npy") as info:
        decode_array(objects.getvalue(), "image")
    assert info.value.status == 400
    with pytest.raises(ApiError, match="dtype int32") as info:
        decode_image(npy_bytes(np.zeros((2, 2, 1), np.int32)), (2, 2, 1))
    assert info.value.status == 422


def test_labels_become_the_footprint_with_an_unlabelled_margin():
    cell = np.arange(16, dtype=np.int64).reshape(4, 4) % 3
    out = check_labels(cell, 4, 1, 3, 255, np.uint8, "labels")
    assert out.shape == (6, 6) and out.dtype == np.uint8
    assert (out[0] == 255).all() and (out[:, -1] == 255).all()
    assert np.array_equal(out[1:5, 1:5], cell)
    footprint = np.zeros((6, 6), np.uint8)  # the margin is never labelled, whatever was sent
    assert (check_labels(footprint, 4, 1, 3, 255, np.uint8, "labels")[0] == 255).all()
    with pytest.raises(ApiError, match="holds 3; expected class ids 0..2"):
        check_labels(np.full((4, 4), 3), 4, 0, 3, 255, np.uint8, "labels")


def test_a_label_bundle_names_its_cells():
    arrays = {(0, 1): np.zeros((2, 2), np.uint8), (12, 3): np.ones((2, 2), np.uint8)}
    back = decode_label_bundle(npz_bytes(arrays))
    assert set(back) == set(arrays) and np.array_equal(back[(12, 3)], arrays[(12, 3)])
    buffer = io.BytesIO()
    np.savez(buffer, north=np.zeros(2))
    with pytest.raises(ApiError, match="expected names ROW_COL"):
        decode_label_bundle(buffer.getvalue())
