"""``novelmap.device.resolve_device``: the one place that picks a torch device, and the
fcn segmenter on it (here: the CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from support_segmenters import textured_cells

from novelmap import device as device_module
from novelmap.device import DEVICE_NAMES, resolve_device
from novelmap.errors import UserError
from novelmap_segmenter_fcn.params import FCNParams
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

torch.set_num_threads(1)


def test_names():
    assert DEVICE_NAMES == ("auto", "cpu", "cuda", "mps")
    assert resolve_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize(
    ("cuda", "mps", "expected"),
    [(False, False, "cpu"), (True, False, "cuda"), (False, True, "mps"), (True, True, "cuda")],
)
def test_auto_prefers_cuda_then_mps_then_the_cpu(monkeypatch, cuda, mps, expected):
    monkeypatch.setattr(device_module, "cuda_available", lambda: cuda)
    monkeypatch.setattr(device_module, "mps_available", lambda: mps)
    assert resolve_device("auto") == torch.device(expected)
    if cuda:
        assert resolve_device("cuda") == torch.device("cuda")
    if mps:
        assert resolve_device("mps") == torch.device("mps")


@pytest.mark.parametrize("name", ["cuda", "mps"])
def test_an_unavailable_device_is_one_line(monkeypatch, name):
    monkeypatch.setattr(device_module, "cuda_available", lambda: False)
    monkeypatch.setattr(device_module, "mps_available", lambda: False)
    with pytest.raises(UserError) as info:
        resolve_device(name, "fcn segmenter")
    assert len(info.value.lines) == 1 and "\n" not in str(info.value)
    assert str(info.value).startswith(f"fcn segmenter: device '{name}' is not available (")
    assert str(info.value).endswith("use 'cpu' or 'auto'")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_on_this_machine_is_a_clean_error():
    with pytest.raises(UserError) as info:
        FCNSegmenter(device="cuda")
    assert len(info.value.lines) == 1
    assert "device 'cuda' is not available" in str(info.value)
    assert info.value.__cause__ is None


def test_unknown_names_are_refused():
    with pytest.raises(
        UserError, match="unknown device 'gpu'; expected one of auto, cpu, cuda, mps"
    ):
        resolve_device("gpu")
    with pytest.raises(ValidationError, match="device"):
        FCNParams(device="gpu")


def test_auto_and_cpu_give_the_same_numbers_here(tmp_path):
    if resolve_device("auto").type != "cpu":
        pytest.skip("auto is not the CPU on this machine")
    images, labels = textured_cells(3, 32, np.random.default_rng(0))
    runs = []
    for name in ("auto", "cpu"):
        seg = FCNSegmenter(width=0.0625, epochs=2, batch_size=2, device=name, val_fraction=0)
        seg.fit(images, labels, n_classes=2, ignore_index=255, seed=0)
        assert seg.device_ == torch.device("cpu")
        proba, emb = seg.predict_and_embed(images)
        assert isinstance(emb, np.ndarray) and emb.dtype == np.float32
        assert isinstance(proba, np.ndarray) and proba.dtype == np.float32
        runs.append((proba, emb, seg.network_.state_dict()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert all(torch.equal(v, runs[1][2][k]) for k, v in runs[0][2].items())
    seg.save(str(tmp_path / "m.pt"))
    back = FCNSegmenter(device="cpu").load(str(tmp_path / "m.pt"))
    assert back.device_ == torch.device("cpu")
    np.testing.assert_array_equal(back.predict_proba(images), runs[1][0])
