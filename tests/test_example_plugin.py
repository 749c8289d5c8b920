"""The example third-party plugin ``examples/novelmap-mahalanobis``.

Two halves. The estimator and its statistics are unit-tested in-process, with
the example's ``src`` folder put on ``sys.path``. The packaging is tested the
way a user meets it: the example is pip-installed into a temporary folder and
the ``novelmap`` command, run in a subprocess with that folder on
``PYTHONPATH``, must find it through its entry point alone.
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from support_examples import install_examples, run_python

from novelmap.errors import UserError
from novelmap.interfaces import Cell, LabelledPool, Segmenter
from novelmap.registry import get_registry

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "novelmap-mahalanobis"
sys.path.insert(0, str(EXAMPLE / "src"))

from novelmap_mahalanobis.estimator import MahalanobisNovelty, MahalanobisParams  # noqa: E402
from novelmap_mahalanobis.gaussian import fit_gaussian, ledoit_wolf_shrinkage  # noqa: E402

# -- the statistics ----------------------------------------------------------------

# Four points whose maximum-likelihood covariance is diag(2, 0.5), mean 0.
CROSS = np.array([[2.0, 0.0], [-2.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def test_exact_distance_with_known_diagonal_covariance():
    g = fit_gaussian(CROSS, shrinkage=0.0)
    # d^2 = x^2 / 2 + y^2 / 0.5
    d = g.distance(np.array([[2.0, 1.0], [2.0, 0.0], [0.0, 0.0], [0.0, -3.0]]))
    np.testing.assert_allclose(d, [2.0, np.sqrt(2.0), 0.0, np.sqrt(18.0)], rtol=1e-12, atol=1e-12)


def test_exact_distance_with_fixed_shrinkage():
    # mu = trace / p = 1.25; Sigma = 0.5 * diag(2, 0.5) + 0.5 * 1.25 * I = diag(13/8, 7/8),
    # so d^2(2, 1) = 4 * 8/13 + 8/7 = 328/91.
    g = fit_gaussian(CROSS, shrinkage=0.5)
    assert g.shrinkage == 0.5
    np.testing.assert_allclose(g.distance(np.array([[2.0, 1.0]])), [np.sqrt(328 / 91)], rtol=1e-12)


def test_exact_distance_with_correlated_covariance():
    # The cross rotated by 45 degrees has a non-diagonal covariance; the distance
    # of the rotated query must not change.
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rotation = np.array([[c, s], [-s, c]])
    g = fit_gaussian(CROSS @ rotation + [3.0, -1.0], shrinkage=0.0)
    query = np.array([[2.0, 1.0]]) @ rotation + [3.0, -1.0]
    np.testing.assert_allclose(g.distance(query), [2.0], rtol=1e-12)


def test_distance_of_the_mean_is_zero():
    x = np.random.default_rng(0).normal(size=(200, 5)) * [1, 2, 3, 4, 5] + 7
    for shrinkage in (None, 0.0, 0.3, 1.0):
        g = fit_gaussian(x, shrinkage)
        assert g.distance(x.mean(axis=0, keepdims=True))[0] == pytest.approx(0.0, abs=1e-12)


def test_far_point_scores_higher_than_every_sample():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 4))
    g = fit_gaussian(x)
    direction = np.array([1.0, -1.0, 0.5, 0.0])
    steps = g.distance(np.outer([0.0, 1.0, 2.0, 4.0, 8.0], direction))
    assert np.all(np.diff(steps) > 0)
    assert g.distance(10 * direction[None])[0] > g.distance(x).max()


def test_vectors_without_spread_give_euclidean_distance():
    g = fit_gaussian(np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]))
    np.testing.assert_allclose(g.distance(np.array([[4.0, 6.0], [1.0, 2.0]])), [5.0, 0.0])


def _ledoit_wolf_by_definition(x: np.ndarray) -> float:
    """The intensity straight from Ledoit & Wolf (2004), Lemma 3.2, one vector at a time."""
    x = x - x.mean(axis=0)
    n, p = x.shape
    s = x.T @ x / n
    m = np.trace(s) / p
    d2 = np.sum((s - m * np.eye(p)) ** 2) / p
    b2 = sum(np.sum((np.outer(v, v) - s) ** 2) for v in x) / (n**2 * p)
    return min(b2, d2) / d2


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 30), p=st.integers(1, 6))
def test_ledoit_wolf_matches_its_definition(seed, n, p):
    x = np.random.default_rng(seed).normal(size=(n, p)) * np.arange(1, p + 1)
    expected = _ledoit_wolf_by_definition(x) if p > 1 else 0.0
    got = ledoit_wolf_shrinkage(x - x.mean(axis=0))
    assert 0.0 <= got <= 1.0
    # With p = 1 the target is S itself (d2 = 0): nothing to shrink.
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_ledoit_wolf_does_not_shrink_an_isotropic_covariance():
    cross = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert ledoit_wolf_shrinkage(cross) == 0.0


def test_ledoit_wolf_shrinks_little_with_many_vectors_and_much_with_few():
    rng = np.random.default_rng(2)
    scales = np.array([3.0, 1.0, 0.5])
    assert ledoit_wolf_shrinkage(rng.normal(size=(20_000, 3)) * scales) < 0.01
    few = rng.normal(size=(5, 40))
    assert ledoit_wolf_shrinkage(few - few.mean(axis=0)) > 0.5


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p=st.integers(1, 5), shrinkage=st.floats(0.01, 1.0))
def test_distance_matches_the_formula_with_the_inverse(seed, p, shrinkage):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(3 * p + 2, p)) @ rng.normal(size=(p, p))
    queries = rng.normal(size=(7, p)) * 3
    mean = x.mean(axis=0)
    s = np.cov(x, rowvar=False, bias=True).reshape(p, p)
    sigma = (1 - shrinkage) * s + shrinkage * np.trace(s) / p * np.eye(p)
    diff = queries - mean
    expected = np.sqrt(np.einsum("ij,jk,ik->i", diff, np.linalg.inv(sigma), diff))
    got = fit_gaussian(x, shrinkage).distance(queries)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), p=st.integers(1, 5))
def test_unshrunk_distance_is_invariant_under_affine_maps(seed, p):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(4 * p + 4, p))
    queries = rng.normal(size=(6, p)) * 2
    # A well-conditioned invertible map: rotation times scales in [e^-1, e].
    q, _ = np.linalg.qr(rng.normal(size=(p, p)))
    a = q * np.exp(rng.uniform(-1, 1, size=p))
    b = rng.normal(size=p) * 10
    plain = fit_gaussian(x, 0.0).distance(queries)
    mapped = fit_gaussian(x @ a + b, 0.0).distance(queries @ a + b)
    np.testing.assert_allclose(mapped, plain, rtol=1e-6)


def test_fit_gaussian_rejects_bad_input():
    with pytest.raises(ValueError, match=r"shape \(n >= 1, p\), got shape \(0, 3\)"):
        fit_gaussian(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"shrinkage must lie in \[0, 1\], got 1.5"):
        fit_gaussian(CROSS, 1.5)


# -- the estimator ------------------------------------------------------------------


class BlockMeanSegmenter(Segmenter):
    """A stand-in segmenter: the embedding of a patch is the mean colour of its
    ``patch x patch`` pixel block, so a test controls embeddings through pixels."""

    default_layer = "blocks"

    def __init__(self, patch: int = 4):
        self.patch = patch
        self.layers_asked: list[str | None] = []

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images):
        raise NotImplementedError

    def embed(self, images, layer=None):
        self.layers_asked.append(layer)
        n, h, w, c = images.shape
        p = self.patch
        blocks = images.reshape(n, h // p, p, w // p, p, c)
        return blocks.mean(axis=(2, 4)).astype(np.float32)


def _pool(n: int = 12, size: int = 8, bands: int = 3, seed: int = 0) -> LabelledPool:
    rng = np.random.default_rng(seed)
    images = rng.uniform(0.3, 0.7, size=(n, size, size, bands)).astype(np.float32)
    cells = tuple(Cell(i // 4, i % 4) for i in range(n))
    return LabelledPool(cells, images, np.zeros((n, size, size), np.int64))


def test_score_gives_patch_heatmaps_where_the_novel_patch_is_highest():
    pool = _pool()
    est = MahalanobisNovelty(shrinkage=0.1).fit(pool, BlockMeanSegmenter(), seed=0)
    image = np.full((1, 8, 8, 3), 0.5, np.float32)
    image[0, 4:, :4] = [1.0, 0.0, 1.0]  # the bottom-left 4 x 4 block: a colour never seen
    heat = est.score(image, [Cell(0, 0)])
    assert heat.shape == (1, 2, 2) and heat.dtype == np.float32
    assert np.unravel_index(np.argmax(heat[0]), (2, 2)) == (1, 0)
    assert heat[0, 1, 0] > 5 * np.delete(heat[0].ravel(), 2).max()


def test_fit_embeds_the_default_layer_unless_one_is_given():
    seg = BlockMeanSegmenter()
    est = MahalanobisNovelty().fit(_pool(), seg, seed=0)
    est.score(_pool(n=2).images, [Cell(0, 0), Cell(0, 1)])
    assert est.layer_ == "blocks" and set(seg.layers_asked) == {"blocks"}
    seg = BlockMeanSegmenter()
    MahalanobisNovelty(layer="conv4_1").fit(_pool(), seg, seed=0)
    assert set(seg.layers_asked) == {"conv4_1"}


def test_fit_embeds_in_batches_and_pools_every_patch():
    seg = BlockMeanSegmenter()
    est = MahalanobisNovelty(embed_batch_size=5, max_vectors=None)
    est.fit(_pool(n=12), seg, seed=0)
    assert len(seg.layers_asked) == 3  # 5 + 5 + 2 images
    assert est.n_vectors_ == 12 * 2 * 2


def test_max_vectors_subsamples_reproducibly_from_the_seed():
    x = np.random.default_rng(3).normal(size=(100, 3))
    a = MahalanobisNovelty(max_vectors=10).fit_vectors(x, seed=5)
    b = MahalanobisNovelty(max_vectors=10).fit_vectors(x, seed=5)
    c = MahalanobisNovelty(max_vectors=10).fit_vectors(x, seed=6)
    assert a.n_vectors_ == 10
    np.testing.assert_array_equal(a.gaussian_.mean, b.gaussian_.mean)
    assert not np.array_equal(a.gaussian_.mean, c.gaussian_.mean)
    full = MahalanobisNovelty(max_vectors=100).fit_vectors(x, seed=5)
    assert full.n_vectors_ == 100
    np.testing.assert_allclose(full.gaussian_.mean, x.mean(axis=0))


def test_fitting_twice_with_the_same_seed_gives_identical_scores():
    images = _pool(n=3, seed=9).images
    cells = [Cell(0, i) for i in range(3)]
    scores = [
        MahalanobisNovelty(max_vectors=20)
        .fit(_pool(), BlockMeanSegmenter(), seed=4)
        .score(images, cells)
        for _ in range(2)
    ]
    np.testing.assert_array_equal(scores[0], scores[1])


class BrokenSegmenter(BlockMeanSegmenter):
    def __init__(self, output):
        super().__init__()
        self.output = output

    def embed(self, images, layer=None):
        return self.output


def test_estimator_errors_say_what_went_wrong():
    est = MahalanobisNovelty()
    with pytest.raises(RuntimeError, match="score called before fit"):
        est.score(_pool(n=1).images, [Cell(0, 0)])
    empty = LabelledPool((), np.zeros((0, 8, 8, 3), np.float32), np.zeros((0, 8, 8), np.int64))
    with pytest.raises(UserError, match=r"fit \(labelled pool\): no images; expected at least one"):
        est.fit(empty, BlockMeanSegmenter(), seed=0)
    with pytest.raises(UserError, match=r"embed returned shape \(2, 2, 3\) for 12 images"):
        est.fit(_pool(), BrokenSegmenter(np.zeros((2, 2, 3))), seed=0)
    nan = np.full((12, 2, 2, 3), np.nan, np.float32)
    with pytest.raises(UserError, match="layer 'blocks' hold NaN or infinite values"):
        est.fit(_pool(), BrokenSegmenter(nan), seed=0)
    est.fit(_pool(), BlockMeanSegmenter(), seed=0)
    with pytest.raises(UserError, match="2 images but 1 cells; expected one each"):
        est.score(_pool(n=2).images, [Cell(0, 0)])
    with pytest.raises(UserError, match=r"expected images of shape \(N, H, W, C\), got shape"):
        est.score(np.zeros((8, 8, 3)), [Cell(0, 0)])
    with pytest.raises(UserError, match="embedding vectors hold NaN or infinite values"):
        MahalanobisNovelty().fit_vectors(np.array([[0.0, 1.0], [np.inf, 0.0]]))
    with pytest.raises(UserError, match=r"shape \(n >= 1, D\), got shape \(0, 4\)"):
        MahalanobisNovelty().fit_vectors(np.zeros((0, 4)))
    with pytest.raises(UserError, match=r"expected embedding vectors of shape \(n, 3\)"):
        est.distance(np.zeros((4, 5)))


def test_params_are_the_constructor_and_forbid_unknown_keys():
    assert MahalanobisNovelty.Params is MahalanobisParams  # declared once
    signature = inspect.signature(MahalanobisNovelty).parameters
    assert list(signature) == list(MahalanobisParams.model_fields)
    for name, field in MahalanobisParams.model_fields.items():
        assert signature[name].kind is inspect.Parameter.KEYWORD_ONLY, name
        assert signature[name].default == field.default, name
        assert field.description, name
    assert MahalanobisNovelty().get_params() == MahalanobisParams().model_dump()
    with pytest.raises(ValidationError, match="shrinkge"):
        MahalanobisParams(shrinkge=0.1)
    with pytest.raises(ValidationError, match="less than or equal to 1"):
        MahalanobisParams(shrinkage=1.5)
    # Built directly in Python, the estimator is checked as a config's params are.
    with pytest.raises(UserError) as err:
        MahalanobisNovelty(shrinkge=0.1)
    assert (
        str(err.value)
        == "MahalanobisNovelty.shrinkge: unknown parameter; did you mean 'shrinkage'?"
    )
    with pytest.raises(UserError) as err:
        MahalanobisNovelty(shrinkage=1.5)
    assert str(err.value) == (
        "MahalanobisNovelty.shrinkage: expected a number >= 0 and <= 1, got 1.5"
    )


# -- installed as a third-party distribution ---------------------------------------


_run = run_python


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict[str, str]:
    """Environment for subprocesses that see the example installed in a temporary folder."""
    return install_examples(tmp_path_factory.mktemp("example_plugin"), "novelmap-mahalanobis")


def _plugin_blocks(listing: str) -> dict[str, list[str]]:
    """``novelmap plugins`` output as {header line: its indented parameter lines}."""
    blocks: dict[str, list[str]] = {}
    header = ""
    for line in listing.splitlines():
        if line.startswith(" "):
            blocks[header].append(line.strip())
        else:
            header = line
            blocks[header] = []
    return blocks


def test_plugins_lists_the_example_with_its_distribution_and_parameters(plugin_env):
    out = _run(["-m", "novelmap.cli", "plugins", "--kind", "novelty"], plugin_env)
    assert out.returncode == 0, out.stderr
    blocks = _plugin_blocks(out.stdout)
    [header] = [h for h in blocks if h.split()[:2] == ["novelty", "mahalanobis"]]
    assert "[novelmap-mahalanobis]" in header
    assert "Mahalanobis distance" in header
    params = {
        line.split(" = ")[0]: line.split(" = ")[1].split("  -- ")[0] for line in blocks[header]
    }
    assert params == {
        "layer": "None",
        "shrinkage": "None",
        "max_vectors": "20000",
        "embed_batch_size": "32",
    }
    assert any(h.split()[:2] == ["novelty", "knn"] and "[novelmap]" in h for h in blocks)


def test_disabled_autoload_hides_the_example_but_keeps_the_builtins(plugin_env):
    env = {**plugin_env, "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD": "1"}
    out = _run(["-m", "novelmap.cli", "plugins"], env)
    assert out.returncode == 0, out.stderr
    assert "mahalanobis" not in out.stdout
    assert "novelmap-mahalanobis" not in out.stdout
    novelty = [h.split()[1] for h in _plugin_blocks(out.stdout) if h.startswith("novelty ")]
    assert "knn" in novelty


def _write_config(path: Path, **sections) -> Path:
    path.write_text(yaml.safe_dump(sections), encoding="utf-8")
    return path


def _builtins_missing() -> list[str]:
    """Default plugins of a pipeline config that are not registered (yet)."""
    registry = get_registry()
    wanted = [
        ("world", "synthetic"),
        ("segmenter", "fcn"),
        ("planner", "ipp"),
        ("planner", "small_lawnmower"),
    ]
    return [f"{kind} {name}" for kind, name in wanted if name not in registry.names(kind)]


def test_a_config_with_the_example_validates_with_defaults_filled_in(plugin_env, tmp_path):
    if missing := _builtins_missing():
        pytest.skip(f"the config's default plugins are not registered yet: {', '.join(missing)}")
    config = _write_config(
        tmp_path / "pipeline.yaml", novelty={"name": "mahalanobis", "params": {"shrinkage": 0.25}}
    )
    out = _run(["-m", "novelmap.cli", "validate", str(config), "--show"], plugin_env)
    assert out.returncode == 0, out.stderr
    first, _, shown = out.stdout.partition("\n")
    assert "mahalanobis novelty" in first
    assert yaml.safe_load(shown)["novelty"] == {
        "name": "mahalanobis",
        "params": {"layer": None, "shrinkage": 0.25, "max_vectors": 20000, "embed_batch_size": 32},
    }


def test_a_misspelt_parameter_of_the_example_is_one_line_with_a_hint(plugin_env, tmp_path):
    config = _write_config(
        tmp_path / "pipeline.yaml", novelty={"name": "mahalanobis", "params": {"shrinkge": 0.25}}
    )
    out = _run(["-m", "novelmap.cli", "validate", str(config)], plugin_env)
    assert out.returncode == 2
    lines = out.stderr.splitlines()
    expected = (
        "novelmap: error: novelty.params.shrinkge: unknown parameter; did you mean 'shrinkage'?"
    )
    assert lines.count(expected) == 1
    assert "Traceback" not in out.stderr


def test_an_out_of_range_parameter_of_the_example_names_its_bounds(plugin_env, tmp_path):
    config = _write_config(
        tmp_path / "pipeline.yaml", novelty={"name": "mahalanobis", "params": {"shrinkage": 1.5}}
    )
    out = _run(["-m", "novelmap.cli", "validate", str(config)], plugin_env)
    assert out.returncode == 2
    expected = "novelmap: error: novelty.params.shrinkage: expected a number >= 0 and <= 1, got 1.5"
    assert expected in out.stderr.splitlines()


@pytest.mark.slow
def test_a_pipeline_runs_with_the_example_estimator(plugin_env, tmp_path):
    config = _write_config(
        tmp_path / "pipeline.yaml",
        world={"name": "synthetic", "params": {"height": 256, "width": 256}},
        segmenter={"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
        novelty={"name": "mahalanobis", "params": {"shrinkage": 0.1}},
        missions={"count": 2, "energy": 8, "cell_size": 64},
        threads=1,
    )
    out_dir = tmp_path / "run"
    out = _run(["-m", "novelmap.cli", "run", str(config), "--out", str(out_dir), "-q"], plugin_env)
    assert out.returncode == 0, out.stderr
    records = [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["mission"] for r in records] == [1, 2]
    assert all(0.0 <= r["miou"] <= 1.0 for r in records)
