"""One forward pass per survey cell gives both the prediction and the novelty map."""

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE as TINY

from novelmap.geo.grid import Grid
from novelmap.interfaces import MapData
from novelmap.mission.evaluation import evaluate_map
from novelmap.mission.run import run_pipeline
from novelmap.mission.scoring import NoveltyField, score_map
from novelmap.mission.shared_forward import SharedForward
from novelmap.registry import get_registry


class CountingFCN:
    """Counts the forward passes a segmenter runs, by kind."""

    def __init__(self, inner):
        self.inner, self.calls = inner, {"predict_proba": 0, "embed": 0, "predict_and_embed": 0}

    def __getattr__(self, name):
        attr = getattr(self.inner, name)
        if name in self.calls:

            def counted(*args, **kwargs):
                self.calls[name] += 1
                return attr(*args, **kwargs)

            return counted
        return attr


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    image = rng.random((192, 256, 3), dtype=np.float32)
    labels = (image[..., 0] > 0.5).astype(np.int64)
    data = MapData(image=image, labels=labels)
    grid = Grid(3, 4, 64)
    cells = list(grid.cells())
    seg = get_registry().get("segmenter", "fcn").build({"width": 0.0625, "epochs": 1})
    seg.fit(
        grid.stack_images(data, cells),
        grid.stack_labels(data, cells, 255),
        n_classes=2,
        ignore_index=255,
        seed=0,
    )
    return seg, data, grid


@pytest.fixture
def counted(fitted):
    """A ``SharedForward`` over the fitted fcn that counts its passes, and every cell's image."""
    seg, data, grid = fitted
    counting = CountingFCN(seg)
    return SharedForward(counting), counting, grid.stack_images(data, list(grid.cells()))


def test_outside_sharing_every_call_runs_its_own_pass(counted):
    shared, counting, images = counted
    shared.embed(images)
    shared.predict_proba(images)
    shared.predict_proba(images)
    assert counting.calls == {"predict_proba": 2, "embed": 1, "predict_and_embed": 0}
    assert shared.shared_calls == 0


def test_inside_sharing_a_batch_is_predicted_and_embedded_once(fitted, counted):
    seg = fitted[0]
    shared, counting, images = counted
    with shared.sharing():
        emb = shared.embed(images[0:12])  # a view of the same memory, as embed_patches cuts it
        proba = shared.predict_proba(images)
        assert shared.embed(images) is emb
    assert counting.calls == {"predict_proba": 0, "embed": 0, "predict_and_embed": 1}
    assert shared.shared_calls == 2
    np.testing.assert_array_equal(proba, seg.predict_proba(images))
    np.testing.assert_array_equal(emb, seg.embed(images))


def test_another_batch_or_a_copy_is_not_taken_from_the_cache(counted):
    shared, counting, images = counted
    with shared.sharing():
        shared.embed(images)
        shared.predict_proba(images.copy())  # same values, other memory
        shared.predict_proba(images[:6])  # a part: another shape
    assert counting.calls["predict_and_embed"] == 1
    assert counting.calls["predict_proba"] == 2
    assert shared.shared_calls == 0


def test_the_shared_pass_gives_the_separate_passes_results(fitted):
    seg, data, grid = fitted
    estimator = get_registry().get("novelty", "knn").build({"k": 3})
    counting = CountingFCN(seg)
    shared = SharedForward(counting)
    cells = list(grid.cells())
    from novelmap.interfaces import LabelledPool

    pool = LabelledPool(
        tuple(cells[:5]),
        grid.stack_images(data, cells[:5]),
        grid.stack_labels(data, cells[:5], 255),
    )
    estimator.fit(pool, shared, seed=0)
    field_alone, novelty_alone = score_map(estimator, grid, data)
    scores_alone, prediction_alone = evaluate_map(shared, data, grid, 2, 255)
    before = dict(counting.calls)

    field = NoveltyField(grid)
    with shared.sharing():
        scores, prediction = evaluate_map(
            shared,
            data,
            grid,
            2,
            255,
            on_batch=lambda images, batch: field.add(batch, estimator.score(images, batch)),
        )
    np.testing.assert_array_equal(prediction, prediction_alone)
    assert scores == scores_alone
    np.testing.assert_array_equal(field.result()[0], field_alone)
    np.testing.assert_array_equal(field.result()[1], novelty_alone)
    assert (
        counting.calls["predict_and_embed"] - before["predict_and_embed"] == 1
    )  # 12 cells, one batch
    assert counting.calls["predict_proba"] == before["predict_proba"]


def test_on_batch_is_refused_with_overlapping_tiles(fitted):
    seg, data, grid = fitted
    with pytest.raises(ValueError, match="overlap 0"):
        evaluate_map(seg, data, grid, 2, 255, overlap=4, on_batch=lambda images, cells: None)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny pipeline as it is: maps saved, the novelty map from the shared pass."""
    return run_pipeline(TINY, out=tmp_path_factory.mktemp("shared") / "run")


def test_a_run_without_saved_maps_skips_the_novelty_map_and_keeps_its_numbers(tmp_path, tiny_run):
    """With ``save_maps`` off and a calibration map, the novelty map is skipped
    altogether; with it on, it comes from the shared pass. The mIoU is the same."""
    shared_run = tiny_run
    skipped = run_pipeline({**TINY, "output": {"save_maps": False}}, out=tmp_path / "skipped")
    for a, b in zip(shared_run.records, skipped.records, strict=True):
        assert a["miou"] == b["miou"]
        assert a["alpha"] == b["alpha"] and a["beta"] == b["beta"]
    assert not (tmp_path / "skipped" / "missions" / "002" / "maps.npz").exists()
    # The oracle reads every cell's novelty: the map is scored even without saved maps.
    oracle = {**TINY, "planner": {"name": "oracle"}, "output": {"save_maps": False}}
    assert len(run_pipeline(oracle, out=tmp_path / "oracle").records) == 2


def test_a_sampled_run_keeps_the_novelty_map_whole_and_records_its_bound(tmp_path, tiny_run):
    """``evaluation.sample``: the cells outside the sample are scored without the shared
    pass (docs/config.md); the mIoU is within the bound the record carries."""
    sampled = run_pipeline({**TINY, "evaluation": {"sample": 0.5}}, out=tmp_path / "sampled")
    for full, part in zip(tiny_run.records, sampled.records, strict=True):
        # The evaluation feeds nothing back: the same flights, pool and thresholds.
        assert (part["labelled_images"], part["alpha"], part["beta"]) == (
            full["labelled_images"],
            full["alpha"],
            full["beta"],
        )
        assert part["evaluation_sample"]["cells"] == 8 and part["evaluation_sample"]["of"] == 16
        assert "evaluation_sample" not in full
        assert abs(part["miou"] - full["miou"]) <= part["evaluation_sample"]["miou_bound"]
    maps = np.load(tmp_path / "sampled" / "missions" / "002" / "maps.npz")
    whole = np.load(tiny_run.run_dir / "missions" / "002" / "maps.npz")
    assert np.isfinite(maps["cell_novelty"]).all()
    np.testing.assert_allclose(maps["cell_novelty"], whole["cell_novelty"], rtol=1e-4)
    assert (maps["prediction"] == 255).mean() == pytest.approx(0.5)  # the unsampled half
