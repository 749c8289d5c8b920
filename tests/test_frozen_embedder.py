"""``embedding.source: frozen``: estimators and rules embed with a copy of the segmenter
fitted once on the first labelled pool (issue 23)."""

import copy

import numpy as np
import pytest
from support_experiments import interrupted_run, without_times

from novelmap.config import load_config
from novelmap.errors import UserError
from novelmap.interfaces import Segmenter
from novelmap.mission.build import build_components, initial_state
from novelmap.mission.embedder import FrozenEmbeddings
from novelmap.mission.learn import learn
from novelmap.mission.run import run_pipeline
from novelmap.mission.select import labelled_pool
from novelmap.preflight import preflight
from novelmap.registry import get_registry

FCN = {"width": 0.0625, "epochs": 1, "augment": False}


def _config(**embedding):
    return {
        "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
        "segmenter": {"name": "fcn", "params": dict(FCN)},
        "missions": {"count": 3, "energy": 6, "cell_size": 64},
        "embedding": {"source": "frozen", "params": {"freeze": "encoder"}, **embedding},
        "threads": 1,
    }


# -- the config --------------------------------------------------------------------------


def test_the_default_is_the_segmenter_and_leaves_the_hash_as_it_was():
    plain = load_config({})
    assert plain.embedding.source == "segmenter" and plain.embedding.params == {}
    assert load_config({"embedding": {"source": "segmenter"}}).config_hash() == plain.config_hash()
    assert (
        load_config(_config()).config_hash()
        != load_config({k: v for k, v in _config().items() if k != "embedding"}).config_hash()
    )


def test_params_are_checked_as_the_segmenters_and_kept_where_they_differ():
    config = load_config(_config())
    assert config.embedding.params == {"freeze": "encoder"}  # the segmenter's own are not repeated
    same = load_config(_config(params={"width": 0.0625}))
    assert same.embedding.params == {}
    with pytest.raises(UserError) as exc:
        load_config(_config(params={"freez": "encoder"}))
    assert exc.value.lines == ("embedding.params.freez: unknown parameter; did you mean 'freeze'?",)
    with pytest.raises(UserError) as exc:
        load_config({"embedding": {"params": {"freeze": "encoder"}}})
    assert exc.value.lines == (
        "embedding: params given, but source is segmenter; they are used with frozen",
    )


# -- the view ----------------------------------------------------------------------------


class _Fixed(Segmenter):
    """Answers with constants: ``value`` everywhere, as probabilities and as embeddings."""

    def __init__(self, value, layer):
        self.value, self.default_layer = value, layer

    def fit(self, images, labels, **options):
        self.fitted = True
        return self

    def predict_proba(self, images):
        return np.full((len(images), 2, 2, 3), self.value, np.float32)

    def embed(self, images, layer=None):
        return np.full((len(images), 1, 1, 4), self.value if layer is None else -1, np.float32)

    def held_out(self):
        return np.array([self.value])

    def extra(self):
        return self.value


def test_the_view_embeds_with_the_embedder_and_predicts_with_the_segmenter():
    view = FrozenEmbeddings(_Fixed(1.0, "a"), _Fixed(2.0, "b"))
    images = np.zeros((3, 2, 2, 3), np.float32)
    assert view.default_layer == "b"
    assert view.predict_proba(images).max() == 1.0 and view.embed(images).max() == 2.0
    assert view.embed(images, "conv1").max() == -1  # the layer is passed on
    proba, emb = view.predict_and_embed(images)
    assert (proba.max(), emb.max()) == (1.0, 2.0)
    assert view.held_out().tolist() == [1.0] and view.extra() == 1.0
    view.fit(images, np.zeros((3, 2, 2), np.int64))
    assert view.inner.fitted and not hasattr(view.embedder, "fitted")


# -- in the mission loop -----------------------------------------------------------------


def test_the_embedder_is_fitted_once_and_its_embeddings_stay_while_the_segmenter_moves():
    config = load_config(_config())
    registry = get_registry()
    parts = build_components(config, registry, preflight(config, registry))
    state = initial_state(parts)
    assert state.embedder_pending and isinstance(parts.seen, FrozenEmbeddings)
    cells = list(parts.grid.cells())
    probe = parts.grid.stack_images(parts.world.survey, cells[:3])

    state = state.with_pool(cells[:4])
    state, _ = learn(parts, state, 1, labelled_pool(parts, state))
    assert not state.embedder_pending
    frozen, moving = parts.embedder.embed(probe), parts.segmenter.embed(probe)
    np.testing.assert_array_equal(parts.seen.embed(probe), frozen)
    np.testing.assert_array_equal(
        parts.seen.predict_proba(probe), parts.segmenter.predict_proba(probe)
    )

    state = state.with_pool(cells[4:10])
    state, _ = learn(parts, state, 2, labelled_pool(parts, state))
    np.testing.assert_array_equal(parts.embedder.embed(probe), frozen)  # never fitted again
    assert not np.array_equal(parts.segmenter.embed(probe), moving)  # the segmenter was
    # The estimator was fitted through the view: its pool vectors are the frozen copy's.
    assert parts.estimator.segmenter_ is parts.seen


def test_a_resumed_run_refits_the_same_embedder_and_matches_the_uninterrupted_one(tmp_path):
    config = _config()
    whole = run_pipeline(copy.deepcopy(config), out=tmp_path / "whole")
    plain = {k: v for k, v in config.items() if k != "embedding"}
    other = run_pipeline(plain, out=tmp_path / "plain")
    # The novelty the planner flew on differs: the frozen copy is not the segmenter.
    assert [r["alpha"] for r in whole.records] != [r["alpha"] for r in other.records]

    interrupted_run(copy.deepcopy(config), tmp_path / "run", after=2)
    resumed = run_pipeline(config, out=tmp_path / "run")
    assert without_times(resumed.records) == without_times(whole.records)
