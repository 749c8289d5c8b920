"""The ``fcn`` segmenter through the ``Segmenter`` interface: shapes, learning,
determinism, warm start, checkpoints, errors and plugin registration."""

from __future__ import annotations

import math
import pickle
import re

import numpy as np
import pluggy
import pytest
import torch
import torch.utils.deterministic
from pydantic import ValidationError
from support_segmenters import fit_recording_epochs, textured_cells

from novelmap import hookspecs
from novelmap.errors import UserError
from novelmap.interfaces import Segmenter
from novelmap.registry import Registry
from novelmap_segmenter_fcn import plugin
from novelmap_segmenter_fcn.network import LAYER_NAMES, scaled_channels
from novelmap_segmenter_fcn.params import FCNParams
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

torch.set_num_threads(1)
IGNORE = 255
#: A very small network, trained for a few steps: what shape and bookkeeping tests need.
QUICK = {"width": 0.0625, "epochs": 2, "batch_size": 2, "val_fraction": 0.0}


def random_pool(n: int, size: int | tuple[int, int], bands: int, k: int = 3, seed: int = 0):
    h, w = (size, size) if isinstance(size, int) else size
    rng = np.random.default_rng(seed)
    return rng.random((n, h, w, bands), dtype=np.float32), rng.integers(0, k, (n, h, w))


def quick_fit(images, labels, k: int = 3, seed: int = 0, **params) -> FCNSegmenter:
    seg = FCNSegmenter(**{**QUICK, **params})
    return seg.fit(images, labels, n_classes=k, ignore_index=IGNORE, seed=seed)


def state(seg: FCNSegmenter) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in seg.network_.state_dict().items()}


def same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def textured():
    return textured_cells(4, 64, np.random.default_rng(0))


# -- shapes -------------------------------------------------------------------
@pytest.mark.parametrize(
    "size,bands", [(64, 3), (128, 4), (96, 6), (100, 3), ((64, 96), 4), ((40, 72), 3)]
)
def test_output_shapes(size, bands):
    images, labels = random_pool(2, size, bands)
    seg = quick_fit(images, labels, max_steps=1)
    h, w = images.shape[1:3]
    proba = seg.predict_proba(images)
    assert proba.shape == (2, h, w, 3) and proba.dtype == np.float32
    np.testing.assert_allclose(proba.sum(axis=-1), 1.0, atol=1e-5)
    emb = seg.embed(images, "conv5_1")
    assert emb.shape == (2, math.ceil(h / 16), math.ceil(w / 16), scaled_channels(512, 0.0625))
    assert emb.dtype == np.float32


def test_layer_grids_of_a_128_px_cell():
    images, labels = random_pool(1, 128, 3)
    seg = quick_fit(images, labels, max_steps=1, width=0.125)
    assert seg.default_layer == "conv1_2" == FCNSegmenter.default_layer
    assert seg.embed(images).shape == (1, 128, 128, 8)
    assert seg.embed(images, "conv5_1").shape == (1, 8, 8, 64)
    assert seg.embed(images, "pool5").shape == (1, 4, 4, 64)
    assert seg.embed(images, "conv1_1").shape == (1, 128, 128, 8)
    assert (seg.embed(images) >= 0).all()  # post-ReLU


def test_predict_and_embed_equals_separate_calls():
    images, labels = random_pool(5, 64, 4)
    seg = quick_fit(images, labels, predict_batch_size=2)
    for layer in (None, "conv4_2", "pool2"):
        proba, emb = seg.predict_and_embed(images, layer)
        np.testing.assert_allclose(proba, seg.predict_proba(images), rtol=0, atol=1e-6)
        np.testing.assert_allclose(emb, seg.embed(images, layer), rtol=0, atol=1e-6)


def test_batching_does_not_change_predictions():
    images, labels = random_pool(5, 64, 3)
    seg = quick_fit(images, labels)
    one = seg.predict_proba(images)
    seg.predict_batch_size = 2
    np.testing.assert_allclose(seg.predict_proba(images), one, rtol=0, atol=1e-6)


def test_padding_replicates_the_edge():
    # A 100 px image is predicted as its edge-replicated 128 px version, cropped.
    images, labels = random_pool(1, 100, 3)
    seg = quick_fit(images, labels)
    padded = np.pad(images, ((0, 0), (0, 28), (0, 28), (0, 0)), mode="edge")
    np.testing.assert_allclose(
        seg.predict_proba(images), seg.predict_proba(padded)[:, :100, :100], atol=1e-6
    )
    np.testing.assert_allclose(
        seg.embed(images, "conv5_1"), seg.embed(padded, "conv5_1")[:, :7, :7], atol=1e-6
    )


# -- learning -----------------------------------------------------------------
def test_overfits_a_tiny_textured_set(textured):
    images, labels = textured
    seg = FCNSegmenter(
        width=0.125, epochs=30, batch_size=4, val_fraction=0, augment=False, dropout=0, lr=3e-3
    )
    _, calls = fit_recording_epochs(seg, images, labels, 2, IGNORE)
    losses = [loss for _, loss in calls]
    assert losses[0] == pytest.approx(math.log(2), abs=1e-4)  # zero-initialised scores
    assert losses[-1] < 0.1 * losses[0]
    accuracy = (seg.predict_proba(images).argmax(axis=-1) == labels).mean()
    assert accuracy > 0.98


@pytest.mark.parametrize(
    "options",
    [
        {"optimizer": "sgd", "lr": 0.01, "batch_norm": False},
        {"class_weights": "inverse_frequency", "upsampling": "bilinear"},
        {"class_weights": "sqrt_inverse_frequency"},
    ],
)
def test_other_options_also_learn(textured, options):
    images, labels = textured  # with augmentation: the textures are rotation-invariant
    seg = FCNSegmenter(width=0.125, epochs=12, batch_size=2, val_fraction=0, dropout=0, **options)
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=1)
    losses = [h["loss"] for h in seg.history_]
    assert min(losses[-3:]) < 0.5 * losses[0]
    assert (seg.predict_proba(images).argmax(axis=-1) == labels).mean() > 0.9


def test_ignored_pixels_are_not_learned(textured):
    # Labels only on the left half: the loss is computed there only, so
    # relabelling nothing but ignored pixels leaves training unchanged.
    images, labels = textured
    half = labels.copy()
    half[..., 32:] = IGNORE
    a = quick_fit(images, half, k=2, augment=False)
    other = half.copy()
    other[..., 40:] = IGNORE  # already ignored there
    b = quick_fit(images, other, k=2, augment=False)
    assert same_state(state(a), state(b))


def test_on_epoch_and_history():
    images, labels = random_pool(6, 32, 3)
    seg = FCNSegmenter(**{**QUICK, "epochs": 3})
    _, calls = fit_recording_epochs(seg, images, labels, 3, IGNORE)
    assert [e for e, _ in calls] == [1, 2, 3]
    assert [h["loss"] for h in seg.history_] == [loss for _, loss in calls]
    assert [h["steps"] for h in seg.history_] == [3, 6, 9]  # 6 cells, batches of 2
    assert all(h["val_loss"] is None for h in seg.history_)


def test_max_steps_ends_training_mid_epoch():
    images, labels = random_pool(6, 32, 3)
    seg = quick_fit(images, labels, epochs=10, max_steps=4)
    assert [h["steps"] for h in seg.history_] == [3, 4]


def test_a_single_small_cell_trains():
    # Batch norm sits in the encoder only, whose smallest map (conv5 of a
    # 32 px tile) still has 4 values per channel for a batch of one.
    images, labels = random_pool(1, 20, 3)
    seg = quick_fit(images, labels, epochs=1)
    assert seg.history_[-1]["steps"] == 1 and math.isfinite(seg.history_[-1]["loss"])


def test_early_stopping_keeps_the_best_weights():
    images, labels = random_pool(10, 32, 3)  # noise labels: validation loss soon rises
    # Unweighted, so that the validation loss is the plain NLL computed below.
    seg = FCNSegmenter(
        width=0.0625,
        epochs=12,
        batch_size=2,
        val_fraction=0.3,
        patience=2,
        lr=1e-2,
        class_weights="none",
    )
    seg.fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    assert len(seg.val_indices_) == 3
    val_losses = [h["val_loss"] for h in seg.history_]
    best = int(np.argmin(val_losses))
    assert seg.best_epoch_ == best + 1
    # Stopped `patience` epochs after the best one, unless the budget ran out first.
    assert len(val_losses) == min(best + 1 + 2, 12)
    # The kept weights are the best epoch's: their validation loss is the minimum.
    x = images[seg.val_indices_]
    p = seg.predict_proba(x)
    y = labels[seg.val_indices_]
    nll = -np.log(np.take_along_axis(p, y[..., None], axis=-1)).mean()
    assert nll == pytest.approx(min(val_losses), rel=1e-4)


def test_split_by_class_trains_on_the_only_cell_of_a_class():
    # Class 2 lives in cell 3 only. Seed 0's random split holds that cell
    # out (checked first); by_class keeps it in training and still validates.
    images, labels = random_pool(10, 32, 3, k=2)
    labels[3, :4, :4] = 2
    random = quick_fit(images, labels, val_fraction=0.3, epochs=1, val_split="random")
    assert 3 in random.val_indices_
    by_class = quick_fit(images, labels, val_fraction=0.3, epochs=1)  # the default
    assert 3 not in by_class.val_indices_ and len(by_class.val_indices_) == 3


@pytest.mark.parametrize("unlabelled", [0, 1])
def test_validation_is_dropped_when_one_side_has_no_labels(unlabelled):
    images, labels = random_pool(2, 32, 3)
    labels[unlabelled] = IGNORE  # one of the two cells, whichever the split holds out
    seg = quick_fit(images, labels, val_fraction=0.5, epochs=1)
    assert len(seg.val_indices_) == 0
    assert seg.history_[0]["val_loss"] is None and math.isfinite(seg.history_[0]["loss"])


def test_normalisation_statistics_come_from_the_pool():
    images, labels = random_pool(3, 32, 4)
    images[..., 2] = 0.7  # a constant band is divided by 1, not by ~0
    seg = quick_fit(images, labels, max_steps=1)
    flat = images.reshape(-1, 4).astype(np.float64)
    np.testing.assert_allclose(seg.band_mean_, flat.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(seg.band_std_[[0, 1, 3]], flat.std(axis=0)[[0, 1, 3]], rtol=1e-5)
    assert seg.band_std_[2] == 1.0


# -- determinism ----------------------------------------------------------------
def test_same_seed_same_weights_and_no_global_randomness(textured):
    images, labels = textured
    options = {"dropout": 0.3, "augment": True, "val_fraction": 0.25, "epochs": 2}
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()[1].copy()
    a = state(quick_fit(images, labels, k=2, seed=3, **options))
    b = state(quick_fit(images, labels, k=2, seed=3, **options))
    c = state(quick_fit(images, labels, k=2, seed=4, **options))
    assert same_state(a, b)
    assert not same_state(a, c)
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], numpy_state)


def test_torch_settings_are_restored():
    images, labels = random_pool(2, 32, 3)
    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    fill = torch.utils.deterministic.fill_uninitialized_memory
    seg = quick_fit(images, labels, threads=2)
    seg.predict_proba(images)
    assert torch.get_num_threads() == threads
    assert torch.are_deterministic_algorithms_enabled() == deterministic
    assert torch.utils.deterministic.fill_uninitialized_memory == fill


def test_warm_start_continues_and_cold_start_reinitialises(textured):
    images, labels = textured
    options = {"width": 0.125, "epochs": 4, "batch_size": 4, "val_fraction": 0, "dropout": 0}

    cold = FCNSegmenter(**options, warm_start=False)
    cold.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    once = state(cold)
    cold.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert same_state(state(cold), once)  # refit from scratch: the same weights again

    warm = FCNSegmenter(**options, warm_start_epochs=2)  # warm_start is the default
    warm.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert same_state(state(warm), once)  # the first fit of a warm model starts fresh
    first_losses = [h["loss"] for h in warm.history_]
    assert len(first_losses) == 4  # a fresh fit has ``epochs``
    warm.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert not same_state(state(warm), once)
    assert len(warm.history_) == 2  # a warm one ``warm_start_epochs``
    # It went on from where it was: its first epoch beats the fresh model's last.
    assert warm.history_[0]["loss"] < first_losses[-1]

    every = FCNSegmenter(**options, warm_start_epochs=None)
    every.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    every.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert len(every.history_) == 4  # None: ``epochs`` for every fit


def test_warm_start_refuses_another_class_count():
    images, labels = random_pool(2, 32, 3)
    seg = quick_fit(images, labels, warm_start=True)
    with pytest.raises(UserError, match="3 classes, the new pool 3 bands and 4 classes"):
        seg.fit(images, labels, n_classes=4, ignore_index=IGNORE, seed=0)


# -- checkpoints --------------------------------------------------------------
def test_checkpoint_round_trip(tmp_path, textured):
    images, labels = textured
    seg = quick_fit(images, labels, k=2, width=0.125, upsampling="bilinear", batch_norm=False)
    path = tmp_path / "fcn.pt"
    seg.save(str(path))
    fresh = FCNSegmenter().load(str(path))  # default params: the checkpoint decides the shape
    assert (fresh.width, fresh.upsampling, fresh.batch_norm) == (0.125, "bilinear", False)
    assert (fresh.in_channels_, fresh.n_classes_, fresh.ignore_index_) == (3, 2, IGNORE)
    np.testing.assert_array_equal(fresh.predict_proba(images), seg.predict_proba(images))
    np.testing.assert_array_equal(fresh.embed(images, "pool4"), seg.embed(images, "pool4"))
    np.testing.assert_array_equal(fresh.band_std_, seg.band_std_)
    assert fresh.history_ == seg.history_
    # Loaded weights can be fine-tuned.
    fresh.warm_start = True
    fresh.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)


def test_checkpoint_errors(tmp_path):
    with pytest.raises(UserError, match="missing.pt: no such checkpoint file"):
        FCNSegmenter().load(str(tmp_path / "missing.pt"))
    with pytest.raises(RuntimeError, match="not fitted"):
        FCNSegmenter().save(str(tmp_path / "unfitted.pt"))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A real checkpoint's bytes and payload."""
    images, labels = random_pool(2, 32, 3)
    path = tmp_path_factory.mktemp("ckpt") / "fcn.pt"
    quick_fit(images, labels, max_steps=1).save(str(path))
    return path.read_bytes(), torch.load(path, weights_only=True)


class NotATensor:
    """Pickled into a checkpoint, it makes torch's weights_only reader refuse."""


def _torch_file(payload, **kwargs):
    def write(path, saved):
        torch.save(payload(saved[1]) if callable(payload) else payload, path, **kwargs)

    return write


def _bytes(data):
    def write(path, saved):
        path.write_bytes(data(saved[0]) if callable(data) else data)

    return write


def _without(key):
    return lambda p: {k: v for k, v in p.items() if k != key}


def _with(**changes):
    return lambda p: {**p, **changes}


def _bad_weight(p):
    sd = dict(p["state_dict"])
    first = next(iter(sd))
    sd[first] = torch.zeros(2, 2)
    return {**p, "state_dict": sd}


def _extra_weight(p):
    return {**p, "state_dict": {**p["state_dict"], "head.extra": torch.zeros(1)}}


def _missing_weight(p):
    sd = dict(p["state_dict"])
    sd.pop(next(iter(sd)))
    return {**p, "state_dict": sd}


@pytest.mark.parametrize(
    ("write", "reason"),
    [
        (_bytes(b""), "the file is empty"),
        (_bytes(b"not a checkpoint"), "not a torch zip archive"),
        (
            _bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8))),
            "not a torch zip archive",
        ),
        (_bytes(lambda b: b[: len(b) // 2]), "truncated or damaged zip archive"),
        (_bytes(lambda b: b[:-40]), "truncated or damaged zip archive"),
        (_bytes(lambda b: b[:10]), "truncated or damaged zip archive"),
        (_bytes(lambda b: b"PK\x03\x04" + b"\0" * 100), "truncated or damaged zip archive"),
        (
            _bytes(pickle.dumps({"format": "novelmap.segmenter.fcn"})),
            "not a torch zip archive",
        ),
        (
            _torch_file({"weights": torch.zeros(2)}, _use_new_zipfile_serialization=False),
            "not a torch zip archive",
        ),
        (
            _torch_file({"object": NotATensor()}),
            "it holds Python objects other than tensors and plain values",
        ),
        (_torch_file({"weights": torch.zeros(2)}), "no format 'novelmap.segmenter.fcn' entry"),
        (_torch_file([torch.zeros(2)]), "it holds a list, not a dict"),
        (_torch_file(torch.zeros(2)), "it holds a Tensor, not a dict"),
        (
            _torch_file({"format": "other.tool"}),
            "format 'other.tool', expected 'novelmap.segmenter.fcn'",
        ),
        (_torch_file(_without("state_dict")), "missing state_dict"),
        (_torch_file(_without("band_mean")), "missing band_mean"),
        (_torch_file(_with(in_channels="3")), "in_channels is '3', expected an integer >= 1"),
        (_torch_file(_with(n_classes=0)), "n_classes is 0, expected an integer >= 1"),
        (_torch_file(_with(in_channels=4)), "band_mean is not a float tensor of 4 bands"),
        (_torch_file(_with(params={"width": 0.0625})), "params lack one of width, batch_norm"),
        (
            _torch_file(lambda p: {**p, "params": {**p["params"], "upsampling": "nearest"}}),
            "invalid network parameter upsampling",
        ),
        (_torch_file(_with(state_dict=[1, 2])), "state_dict is not a dict"),
        (_torch_file(_bad_weight), r"weights of another shape: .* is \(2, 2\), the network needs"),
        (_torch_file(_extra_weight), "weights of another network: 1 unexpected, e.g. head.extra"),
        (_torch_file(_missing_weight), "weights of another network: 1 missing, e.g. "),
        (_torch_file(_with(n_classes=5)), "weights of another shape: "),
    ],
)
def test_checkpoint_refusals_are_one_line_in_novelmaps_words(tmp_path, saved, write, reason):
    path = tmp_path / "bad.pt"
    write(path, saved)
    seg = FCNSegmenter(width=0.5)
    with pytest.raises(UserError) as info:
        seg.load(str(path))
    message = str(info.value)
    assert len(info.value.lines) == 1 and "\n" not in message
    prefix = f"{path}: not a novelmap fcn checkpoint ("
    assert message.startswith(prefix) and message.endswith(")"), message
    assert re.search(reason, message[len(prefix) : -1]), message
    assert "weights_only" not in message and "torch.load" not in message
    # Nothing of torch's (its advice included) is chained for --debug to show.
    exc = info.value
    assert exc.__cause__ is None and (exc.__context__ is None or exc.__suppress_context__)
    assert not seg.is_fitted and seg.width == 0.5  # a refused load leaves the instance alone


def test_a_directory_is_not_a_checkpoint(tmp_path):
    with pytest.raises(UserError, match=r"not a novelmap fcn checkpoint \(it is a directory\)"):
        FCNSegmenter().load(str(tmp_path))


def test_another_checkpoint_version_is_named(tmp_path, saved):
    path = tmp_path / "v2.pt"
    torch.save({**saved[1], "version": 2}, path)
    with pytest.raises(UserError, match=r"fcn checkpoint version 2; this novelmap reads version 1"):
        FCNSegmenter().load(str(path))


def test_a_checkpoint_written_by_save_still_loads(tmp_path, saved):
    path = tmp_path / "ok.pt"
    path.write_bytes(saved[0])
    seg = FCNSegmenter(width=0.5).load(str(path))
    assert seg.is_fitted and seg.width == 0.0625 and seg.in_channels_ == 3


# -- held_out -----------------------------------------------------------------
def test_held_out_is_the_early_stopping_split():
    images, labels = random_pool(10, 32, 3)
    seg = FCNSegmenter(**{**QUICK, "val_fraction": 0.3, "epochs": 1})
    assert seg.held_out() is None  # not fitted
    seg.fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    held = seg.held_out()
    assert held.dtype == np.int64 and held.ndim == 1 and len(held) == 3
    np.testing.assert_array_equal(held, seg.val_indices_)
    assert len(set(held.tolist())) == 3 and held.min() >= 0 and held.max() < 10
    held[0] = 99  # a copy: the model's split is not changed through it
    assert 99 not in seg.val_indices_
    # Another seed, another split; the same seed, the same split.
    other = FCNSegmenter(**{**QUICK, "val_fraction": 0.3, "epochs": 1})
    other.fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    np.testing.assert_array_equal(other.held_out(), seg.val_indices_)


def test_held_out_is_none_without_a_split(tmp_path):
    images, labels = random_pool(4, 32, 3)
    seg = quick_fit(images, labels)  # val_fraction 0
    assert seg.held_out() is None
    small = quick_fit(images[:1], labels[:1], val_fraction=0.5)  # one cell: all of it trains
    assert small.held_out() is None
    split = quick_fit(images, labels, val_fraction=0.5)
    assert split.held_out() is not None
    split.save(str(tmp_path / "m.pt"))
    assert split.load(str(tmp_path / "m.pt")).held_out() is None  # a checkpoint has no split


@pytest.mark.parametrize("unlabelled", [0, 1])
def test_held_out_is_none_when_the_split_was_dropped(unlabelled):
    images, labels = random_pool(2, 32, 3)
    labels[unlabelled] = IGNORE
    seg = quick_fit(images, labels, val_fraction=0.5, epochs=1)
    assert seg.held_out() is None


# -- errors -------------------------------------------------------------------
def test_unknown_layer_is_a_clear_error():
    images, labels = random_pool(1, 32, 3)
    seg = quick_fit(images, labels, max_steps=1)
    with pytest.raises(
        UserError, match=r"unknown layer 'conv6_1'; expected one of conv1_1, .*pool5"
    ):
        seg.embed(images, "conv6_1")
    with pytest.raises(UserError, match="unknown layer 'fc7'"):
        seg.predict_and_embed(images, "fc7")
    with pytest.raises(ValidationError, match="embedding_layer"):
        FCNParams(embedding_layer="conv6_1")


@pytest.mark.parametrize(
    "images,labels,message",
    [
        (np.zeros((2, 32, 32), np.float32), np.zeros((2, 32, 32), int), r"shape \(N, H, W, C\)"),
        (np.zeros((2, 32, 32, 3), np.uint8), np.zeros((2, 32, 32), int), "float images"),
        (np.full((1, 32, 32, 3), np.nan, np.float32), np.zeros((1, 32, 32), int), "NaN"),
        (np.zeros((2, 32, 32, 3), np.float32), np.zeros((2, 32, 31), int), "to match the images"),
        (np.zeros((1, 32, 32, 3), np.float32), np.full((1, 32, 32), 3), r"0\.\.2 .* found \[3\]"),
        (np.zeros((1, 32, 32, 3), np.float32), np.full((1, 32, 32), 0.0), "integer class ids"),
        (np.zeros((1, 32, 32, 3), np.float32), np.full((1, 32, 32), IGNORE), "ignore index"),
    ],
)
def test_bad_training_data_is_a_user_error(images, labels, message):
    with pytest.raises(UserError, match=message):
        FCNSegmenter(**QUICK).fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)


def test_prediction_input_errors():
    with pytest.raises(RuntimeError, match="not fitted"):
        FCNSegmenter().predict_proba(np.zeros((1, 32, 32, 3), np.float32))
    images, labels = random_pool(1, 32, 3)
    seg = quick_fit(images, labels, max_steps=1)
    with pytest.raises(UserError, match="trained on 3 bands, got images with 4"):
        seg.predict_proba(np.zeros((1, 32, 32, 4), np.float32))


# -- plugin -------------------------------------------------------------------
def test_registered_as_fcn():
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(plugin, name="segmenter_fcn")
    registry = Registry(pm)
    spec = registry.get("segmenter", "fcn")
    assert spec.params is FCNParams and spec.description
    seg = registry.build("segmenter", "fcn", {"width": 0.25, "epochs": 3})
    assert isinstance(seg, FCNSegmenter) and isinstance(seg, Segmenter)
    assert (seg.width, seg.epochs, seg.lr) == (0.25, 3, 1e-3)
    assert repr(seg) == "FCNSegmenter(width=0.25, epochs=3)"
    with pytest.raises(ValidationError):
        registry.build("segmenter", "fcn", {"widht": 0.25})


def test_params_match_the_constructor():
    # Every parameter has a description, and the class defaults are the model's.
    assert FCNSegmenter().get_params() == FCNParams().model_dump()
    assert all(f.description for f in FCNParams.model_fields.values())
    assert set(FCNParams.model_fields["embedding_layer"].annotation.__args__) == set(LAYER_NAMES)
