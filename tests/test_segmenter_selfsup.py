"""Self-supervised pretraining of the fcn's encoder (``novelmap_segmenter_fcn.selfsup``)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from novelmap.errors import UserError
from novelmap_segmenter_fcn.segmenter import FCNSegmenter
from novelmap_segmenter_fcn.selfsup import write_cached


def _images(n=8, size=32, seed=0):
    rng = np.random.default_rng(seed)
    images = rng.random((n, size, size, 3)).astype(np.float32) * 0.5
    images[: n // 2, : size // 2] += 0.5  # structure for the objectives to learn
    return images


def _segmenter(tmp_path, objective, **params):
    defaults = {
        "width": 0.0625,
        "threads": 1,
        "pretrain_objective": objective,
        "pretrain_steps": params.pop("steps", 12),
        "pretrain_batch_size": 4,
        "pretrain_lr": 3e-3,
        "pretrain_cache_dir": str(tmp_path / "cache"),
    }
    return FCNSegmenter(**{**defaults, **params})


@pytest.mark.parametrize("objective", ["contrastive", "masked"])
def test_each_objective_lowers_its_loss(tmp_path, objective):
    seg = _segmenter(tmp_path, objective, steps=30)
    seg.pretrain(_images(), seed=0)
    loss = seg.pretrain_info_["loss"]
    assert seg.pretrain_info_["steps"] == len(loss) == 30
    assert np.mean(loss[-5:]) < np.mean(loss[:5])


def test_same_seed_same_weights_other_seed_other(tmp_path):
    images = _images()
    a = _segmenter(tmp_path, "masked", pretrain_cache_dir=None)
    b = _segmenter(tmp_path, "masked", pretrain_cache_dir=None)
    c = _segmenter(tmp_path, "masked", pretrain_cache_dir=None)
    a.pretrain(images, seed=1)
    b.pretrain(images, seed=1)
    c.pretrain(images, seed=2)
    ea, eb, ec = (s.pretrain_state_["encoder"] for s in (a, b, c))
    assert all(torch.equal(ea[k], eb[k]) for k in ea)
    assert not all(torch.equal(ea[k], ec[k]) for k in ea)


def test_the_cache_is_hit_for_the_same_key_and_missed_otherwise(tmp_path):
    images = _images()
    first = _segmenter(tmp_path, "contrastive")
    first.pretrain(images, seed=0)
    assert first.pretrain_info_["cached"] is False
    files = list((tmp_path / "cache").iterdir())
    assert [f.suffix for f in files] == [".pt"]  # no temporary file left behind
    again = _segmenter(tmp_path, "contrastive")
    again.pretrain(images, seed=0)
    assert again.pretrain_info_["cached"] is True
    assert again.pretrain_info_["loss"] == first.pretrain_info_["loss"]
    enc1, enc2 = first.pretrain_state_["encoder"], again.pretrain_state_["encoder"]
    assert all(torch.equal(enc1[k], enc2[k]) for k in enc1)
    for change in ({"seed": 1}, {"images": images[:6]}):
        other = _segmenter(tmp_path, "contrastive")
        other.pretrain(change.get("images", images), seed=change.get("seed", 0))
        assert other.pretrain_info_["cached"] is False
    other = _segmenter(tmp_path, "contrastive", pretrain_temperature=0.5)
    other.pretrain(images, seed=0)
    assert other.pretrain_info_["cached"] is False
    # Another thread count is another computation: not served 1-thread weights.
    other = _segmenter(tmp_path, "contrastive", threads=2)
    other.pretrain(images, seed=0)
    assert other.pretrain_info_["cached"] is False
    assert len(list((tmp_path / "cache").iterdir())) == 5


def test_a_damaged_cache_file_is_recomputed(tmp_path):
    images = _images()
    seg = _segmenter(tmp_path, "masked")
    seg.pretrain(images, seed=0)
    path = seg.pretrain_info_["file"]
    with open(path, "wb") as f:
        f.write(b"PK\x03\x04 not really")
    again = _segmenter(tmp_path, "masked")
    again.pretrain(images, seed=0)
    assert again.pretrain_info_["cached"] is False
    assert again.pretrain_info_["file"] == path
    write_cached(Path(path), {"encoder": {}})  # readable, but another layout
    third = _segmenter(tmp_path, "masked")
    third.pretrain(images, seed=0)
    assert third.pretrain_info_["cached"] is False
    enc1, enc3 = seg.pretrain_state_["encoder"], third.pretrain_state_["encoder"]
    assert all(torch.equal(enc1[k], enc3[k]) for k in enc1)


def test_the_first_fit_starts_from_the_pretrained_encoder_with_its_statistics(tmp_path):
    images = _images()
    labels = (images[..., 0] > 0.5).astype(np.int64)
    seg = _segmenter(tmp_path, "masked", epochs=1, max_steps=1, lr=1e-12, augment=False)
    seg.pretrain(images * 0.5, seed=0)  # other statistics than the pool's
    seg.fit(images, labels, n_classes=2, ignore_index=255, seed=0)
    np.testing.assert_array_equal(seg.band_mean_, seg.pretrain_state_["band_mean"])
    state = seg.network_.state_dict()
    conv = "stages.conv3_1.conv.weight"
    # One step at lr 1e-12 leaves the pretrained weights (nearly) unchanged.
    torch.testing.assert_close(state[conv], seg.pretrain_state_["encoder"][conv])
    plain = FCNSegmenter(width=0.0625, threads=1, epochs=1, max_steps=1, lr=1e-12, augment=False)
    plain.fit(images, labels, n_classes=2, ignore_index=255, seed=0)
    assert not torch.allclose(plain.network_.state_dict()[conv], state[conv])


def test_without_warm_start_the_checkpoint_keeps_the_pretrained_encoder(tmp_path):
    images = _images()
    labels = (images[..., 0] > 0.5).astype(np.int64)
    seg = _segmenter(tmp_path, "masked", epochs=1, warm_start=False)
    seg.pretrain(images, seed=0)
    seg.fit(images, labels, n_classes=2, ignore_index=255, seed=0)
    seg.save(str(tmp_path / "a.pt"))
    loaded = _segmenter(tmp_path, "masked", epochs=1, warm_start=False).load(str(tmp_path / "a.pt"))
    enc = seg.pretrain_state_["encoder"]
    assert all(torch.equal(enc[k], loaded.pretrain_state_["encoder"][k]) for k in enc)
    seg.fit(images, labels, n_classes=2, ignore_index=255, seed=1)
    loaded.fit(images, labels, n_classes=2, ignore_index=255, seed=1)
    np.testing.assert_array_equal(seg.predict_proba(images), loaded.predict_proba(images))


def test_a_raster_file_is_a_source(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "site.png"), rng.integers(0, 256, (70, 100, 3), dtype=np.uint8))
    seg = _segmenter(
        tmp_path, "masked", pretrain_source=str(tmp_path / "site.png"), pretrain_tile=32, steps=2
    )
    assert seg.pretrain_on == "own"
    seg.pretrain(None, seed=0)
    assert seg.pretrain_info_["images"] == 2 * 3
    from novelmap_segmenter_fcn.selfsup import read_tiles

    tiles = read_tiles(str(tmp_path / "site.png"), 32)
    bgr = cv2.imread(str(tmp_path / "site.png"))
    assert tiles.shape == (6, 32, 32, 3)
    # Tile (row 0, col 1) in RGB order, scaled by 255.
    np.testing.assert_array_equal(tiles[1], bgr[:32, 32:64, ::-1] / np.float32(255))
    (tmp_path / "text.png").write_text("not an image")
    with pytest.raises(UserError, match="not an 8- or 16-bit image file"):
        read_tiles(str(tmp_path / "text.png"), 32)


def test_sources_and_objectives_say_what_is_wrong_in_one_line(tmp_path):
    with pytest.raises(UserError) as exc:
        FCNSegmenter(pretrain_objective="masked", pretrain_source=str(tmp_path / "nope.tif"))
    assert len(exc.value.lines) == 1 and "calibration or survey_upper_bound" in str(exc.value)
    with pytest.raises(UserError) as exc:
        FCNSegmenter(pretrain_objective="rotation")
    assert len(exc.value.lines) == 1 and "pretrain_objective" in str(exc.value)
    assert FCNSegmenter().pretrain_on is None
    assert FCNSegmenter(pretrain_objective="masked").pretrain_on == "calibration"
    upper = FCNSegmenter(pretrain_objective="masked", pretrain_source="survey_upper_bound")
    assert upper.pretrain_on == "survey"


def test_no_objective_is_a_no_op(tmp_path):
    seg = FCNSegmenter(pretrain_cache_dir=str(tmp_path / "cache"))
    seg.pretrain(_images(), seed=0)
    assert not hasattr(seg, "pretrain_info_") and not (tmp_path / "cache").exists()
