"""The five interfaces every plugin implements, and the small values they exchange.

Conventions (see ``docs/architecture.md``):

* Grid coordinates are ``(row, col)``, row 0 at the top (north). Where an order
  of directions is needed it is N, E, S, W.
* Images are float32, bands last ``(H, W, C)``, scaled to ``[0, 1]`` by the world.
* Labels are integer class ids ``(H, W)``; ``World.ignore_index`` marks pixels
  that losses and metrics skip.
* Novelty: **higher is more novel**. Metrics treat novel (unseen-class) samples
  as the positive class.
* Every random choice takes a seed or a ``numpy.random.Generator`` handed in by
  the pipeline; no plugin touches global random state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from novelmap.mission.calibration import threshold_units

if TYPE_CHECKING:
    from novelmap.geo.windowed import WindowedRaster


class Cell(NamedTuple):
    """A grid cell, ``(row, col)``, row 0 at the top."""

    row: int
    col: int


# Unit steps N, E, S, W as (d_row, d_col); the order is the tie-break order.
DIRECTIONS: tuple[Cell, ...] = (Cell(-1, 0), Cell(0, 1), Cell(1, 0), Cell(0, -1))


@dataclass(frozen=True, eq=False)
class MapData:
    """One orthomosaic at one point in time.

    ``image`` is ``(H, W, C)`` float32 in ``[0, 1]``; ``labels`` is ``(H, W)``
    integer class ids with the world's ignore index where nothing is known.

    Either may be a lazy map array instead of an ndarray (a
    ``novelmap.geo.windowed.WindowedRaster``, for surveys larger than memory): it
    has ``shape``, ``dtype`` and ``ndim``, and ``a[y0:y1, x0:x1]`` reads that
    window from disk and returns an ndarray, already decoded and scaled.
    Code that handles maps reads them window by window (``Grid.cell_image``,
    ``Grid.cell_labels``, ``novelmap.geo.windowed.blocks``); ``np.asarray`` on a
    lazy array reads the whole map into memory. ``novelmap.geo.windowed.is_lazy``
    tells the two kinds apart.
    """

    image: np.ndarray | WindowedRaster
    labels: np.ndarray | WindowedRaster

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.image.shape[0]), int(self.image.shape[1])

    @property
    def bands(self) -> int:
        return int(self.image.shape[2])

    @property
    def in_memory(self) -> bool:
        """Whether both image and labels are ndarrays (nothing is read lazily)."""
        return isinstance(self.image, np.ndarray) and isinstance(self.labels, np.ndarray)


@dataclass(frozen=True, eq=False)
class World:
    """What the drone flies over and what the segmenter is judged on.

    ``survey`` is the map the missions fly and mIoU is measured on.
    ``calibration`` is the same site at another point in time; the novelty
    thresholds alpha and beta are its quartiles. ``test`` is an optional
    held-out map for evaluation.
    """

    survey: MapData
    class_names: tuple[str, ...]
    ignore_index: int = 255
    calibration: MapData | None = None
    test: MapData | None = None
    band_names: tuple[str, ...] = ()
    name: str = "world"
    #: The survey's coordinate reference system (WKT or ``EPSG:n``), ``None`` when
    #: the site is not georeferenced. The calibration and test maps may carry
    #: their own georeferencing in their files; the World keeps only the survey's.
    crs: str | None = None
    #: The survey's pixel-to-CRS affine transform ``(a, b, c, d, e, f)`` as in
    #: rasterio/affine: ``x = a * col + b * row + c``, ``y = d * col + e * row + f``
    #: (of the pixel's top-left corner, GDAL's convention); ``None`` without one.
    transform: tuple[float, float, float, float, float, float] | None = None
    #: RGB colour of each class (0..255) in class-id order, where the user gave
    #: them for every class (an RGB mask's colour table, a label raster's palette).
    class_colours: tuple[tuple[int, int, int], ...] | None = None

    @property
    def n_classes(self) -> int:
        return len(self.class_names)


@dataclass(frozen=True)
class MapInfo:
    """Size and band count of one map, known before its pixels are read.

    ``image_in_memory`` and ``labels_in_memory`` say whether ``load()`` will
    hold the image and the labels as ndarrays (True) or as lazy arrays read
    window by window (False, see ``MapData``); preflight counts only what is
    held in memory.
    """

    height: int
    width: int
    bands: int
    image_in_memory: bool = True
    labels_in_memory: bool = True

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def in_memory(self) -> bool:
        """Whether nothing of the map is read lazily."""
        return self.image_in_memory and self.labels_in_memory


@dataclass(frozen=True)
class WorldInfo:
    """What a world will hold, read from metadata only: the run checks it before
    anything is written or trained. ``calibration`` and ``test`` are ``None``
    when the world has no such map."""

    survey: MapInfo
    class_names: tuple[str, ...]
    calibration: MapInfo | None = None
    test: MapInfo | None = None

    @classmethod
    def of(cls, world: World) -> WorldInfo:
        def info(m: MapData | None) -> MapInfo | None:
            if m is None:
                return None
            return MapInfo(
                *m.shape,
                m.bands,
                image_in_memory=isinstance(m.image, np.ndarray),
                labels_in_memory=isinstance(m.labels, np.ndarray),
            )

        return cls(info(world.survey), world.class_names, info(world.calibration), info(world.test))


class WorldSource(ABC):
    """A world plugin: its parameters go to ``__init__``, ``load`` builds the world."""

    @abstractmethod
    def load(self) -> World:
        """Read or generate the maps. Raise ``novelmap.errors.UserError`` on bad input."""

    def describe(self) -> WorldInfo:
        """Sizes, bands, classes and which maps exist, without reading or painting
        whole maps where the format allows; raise ``UserError`` on bad input, as
        ``load`` would. The default loads the world: override it when that is slow."""
        return WorldInfo.of(self.load())


EpochCallback = Callable[[int, float], None]
"""Called by ``Segmenter.fit`` after each epoch with ``(epoch, loss)``."""


@dataclass(frozen=True)
class SegmenterTags:
    """What the loop reads of a segmenter, in one place (scikit-learn's estimator tags)."""

    #: The imagery ``pretrain`` wants before mission 1: ``None`` (no pretraining;
    #: the pipeline never calls it), ``"calibration"`` (the calibration map's grid
    #: cells), ``"survey"`` (the survey's, for an upper-bound experiment only: that
    #: imagery does not exist before the missions fly) or ``"own"`` (the segmenter
    #: reads imagery it was given itself, e.g. a file; ``pretrain`` gets ``None``).
    pretrain_on: str | None = None


@dataclass(frozen=True)
class NoveltyTags:
    """What the loop and the summaries read of a novelty estimator, in one place."""

    #: ``"control"`` for an estimator that ignores the images (the random
    #: field), so that summaries can tell planner from estimator; else ``None``.
    role: str | None = None


@dataclass(frozen=True)
class PlannerTags:
    """What the loop and the summaries read of a planner, in one place."""

    #: The planner needs a novelty model: mission 1 flies the bootstrap planner.
    requires_novelty: bool = False
    #: The planner is handed every cell's value in ``MissionSpec.cell_novelty``
    #: (the oracle): the loop scores the whole survey for it.
    uses_map_novelty: bool = False
    #: What the planner is in a comparison, so that summaries need no names:
    #: ``"baseline"`` (a fixed coverage pattern, e.g. a lawnmower), ``"oracle"``
    #: (plans on knowledge a drone does not have: the ceiling), or ``None``.
    role: str | None = None


def _legacy_flag(name: str, doc: str) -> property:
    """The attribute a tag replaced, read from the tags; setting it (as plugins
    written before the tags did, on the instance) still works, with a warning
    when the loop reads the tags (:func:`plugin_tags`)."""

    def get(self):
        stored = self.__dict__.get(_LEGACY_PREFIX + name, _UNSET)
        return getattr(plugin_tags(self), name) if stored is _UNSET else stored

    def set(self, value) -> None:
        self.__dict__[_LEGACY_PREFIX + name] = value

    return property(get, set, doc=doc)


_LEGACY_PREFIX = "_legacy_tag_"
_UNSET = object()


class Segmenter(ABC):
    """A semantic segmenter for grid-cell images.

    Parameters go to ``__init__`` (scikit-learn style); ``fit`` learns from a
    labelled pool. Calling ``fit`` again retrains; whether it starts from the
    current weights (warm start) is the plugin's own parameter.
    """

    #: Name of the layer ``embed`` uses by default (``layer=None``); estimators may ask
    #: for another. A segmenter overrides it; one whose default is a parameter reads it
    #: from there (the ``fcn``'s ``default_layer`` is its ``embedding_layer``).
    default_layer: str = "features"

    @abstractmethod
    def fit(
        self,
        images: np.ndarray,
        labels: np.ndarray,
        *,
        n_classes: int,
        ignore_index: int,
        seed: int,
        on_epoch: EpochCallback | None = None,
    ) -> Segmenter:
        """Train on ``images`` ``(N, H, W, C)`` and ``labels`` ``(N, H, W)``; return self."""

    @abstractmethod
    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        """Per-pixel class probabilities ``(N, H, W, n_classes)`` float32."""

    @abstractmethod
    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        """Feature vectors of ``layer`` as a patch grid ``(N, h, w, D)`` float32."""

    def predict_and_embed(
        self, images: np.ndarray, layer: str | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both outputs; segmenters override this to share one forward pass."""
        return self.predict_proba(images), self.embed(images, layer)

    def held_out(self) -> np.ndarray | None:
        """Indices into the last ``fit``'s images that it did not train on (for
        example an early-stopping share), or ``None``. The pipeline calibrates
        alpha and beta on them when the world has no calibration map."""
        return None

    #: What the loop reads of the segmenter (a property where it depends on parameters).
    tags: SegmenterTags = SegmenterTags()
    pretrain_on = _legacy_flag("pretrain_on", "Deprecated: ``tags.pretrain_on``.")

    def pretrain(self, images: np.ndarray | None, *, seed: int) -> None:
        """Learn from unlabelled ``images`` ``(N, H, W, C)`` before the first ``fit``
        (self-supervised); the first fresh ``fit`` then starts from what it learnt.
        Called once per run, before mission 1, never on resume (the checkpoint
        holds the result). Default: nothing."""
        return None

    def save(self, path: str) -> None:
        """Write a checkpoint to exactly ``path`` that ``load`` reads back without executing code."""
        raise NotImplementedError(f"{type(self).__name__} does not save checkpoints")

    def load(self, path: str) -> Segmenter:
        """Read a checkpoint written by ``save``; return self."""
        raise NotImplementedError(f"{type(self).__name__} does not load checkpoints")


@dataclass(frozen=True, eq=False)
class LabelledPool:
    """Every annotated cell so far: images ``(N, H, W, C)``, labels ``(N, H, W)``."""

    cells: tuple[Cell, ...]
    images: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.cells)


class NoveltyEstimator(ABC):
    """Scores images into patch-wise novelty heatmaps; **higher = more novel**.

    ``prepare`` is called once, before the first ``fit``, with the survey
    grid's shape; ``fit`` is called after every mission with the labelled pool
    and the freshly trained segmenter; ``score`` then runs on every image the
    drone takes. Estimators that need the segmenter at scoring time keep it
    from ``fit``.
    """

    #: What the loop and the summaries read of the estimator.
    tags: NoveltyTags = NoveltyTags()
    role = _legacy_flag("role", "Deprecated: ``tags.role``.")

    def prepare(self, grid_shape: tuple[int, int]) -> None:
        """Learn the map's geometry: called once on a fresh estimator, before its first
        ``fit``, with the survey grid's shape ``(rows, cols)`` in cells (a resumed run
        builds a fresh estimator, so it is called there too). Only estimators whose
        heatmaps depend on where a cell lies need it (the random control draws its
        field over the whole grid). Default: nothing."""
        return None

    @abstractmethod
    def fit(self, pool: LabelledPool, segmenter: Segmenter, *, seed: int) -> NoveltyEstimator:
        """Learn what is familiar from ``pool``; return self."""

    @abstractmethod
    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        """Heatmaps ``(N, h, w)`` float for ``images`` ``(N, H, W, C)`` taken at ``cells``."""


@dataclass(frozen=True, eq=False)
class Observation:
    """What the drone sees at its current cell.

    ``heatmap`` is ``(h, w)``; ``novelty`` its mean (the cell's D);
    ``gradient`` the heatmap's mean gradient as ``(d_row, d_col)``, pointing
    towards higher novelty (positive ``d_row`` points south). All three are
    ``None`` while no model exists (the first mission).
    """

    cell: Cell
    energy_left: int
    heatmap: np.ndarray | None = None
    novelty: float | None = None
    gradient: tuple[float, float] | None = None


@dataclass(frozen=True, eq=False)
class MissionMemory:
    """What earlier missions left behind, all ``(rows, cols)`` grids.

    ``annotated``: cells whose images are in the labelled pool (the current
    model was trained on them). ``novelty``: each cell's novelty D as the drone
    observed it, in threshold units of that mission, ``(D - alpha) / (beta -
    alpha)`` (so 0 is alpha, 1 is beta), NaN where never observed; the latest
    observation wins. ``gradient``: ``(rows, cols, 2)``, the heatmap's mean
    gradient ``(d_row, d_col)`` observed there (NaN where never observed).
    ``mission``: the mission that made the observation, 0 where none did.
    ``overview``: the coarse value of each cell seen from altitude before this
    mission (``missions.overview``), in threshold units of the overview's own
    quantiles (0 is its lower, 1 its upper quantile of ``evaluation.quantiles``),
    NaN where the pass did not see; ``None`` without an overview. It is
    recomputed for every mission with the current model and not stored.

    The pipeline keeps it in its mission state (``novelmap.mission.base.MissionState``):
    every scored observation of a mission is remembered (an observation
    without a finite novelty is not, so the cell keeps what it had), cells
    enter ``annotated`` when they enter the pool, and the mission's
    ``state/memory.npz`` stores it for resuming. Mission 1 starts from
    :meth:`empty`; a planner gets a read-only copy taken when its mission is
    planned, so what the drone observes during the mission reaches planners
    from the next mission on. Flown cells that were not annotated (under
    ``missions.annotation_budget``, or on an unannotated return leg) are not
    in ``annotated``, but their observations are remembered.
    """

    annotated: np.ndarray
    novelty: np.ndarray
    gradient: np.ndarray
    mission: np.ndarray
    overview: np.ndarray | None = None

    #: The arrays, in the order of the fields (the keys of ``memory.npz``);
    #: ``overview`` is optional and comes after them.
    FIELDS = ("annotated", "novelty", "gradient", "mission")

    @classmethod
    def empty(cls, grid_shape: tuple[int, int]) -> MissionMemory:
        rows, cols = grid_shape
        return cls(
            annotated=np.zeros((rows, cols), dtype=bool),
            novelty=np.full((rows, cols), np.nan),
            gradient=np.full((rows, cols, 2), np.nan),
            mission=np.zeros((rows, cols), dtype=np.int64),
        )

    @property
    def shape(self) -> tuple[int, int]:
        """The grid shape ``(rows, cols)``."""
        return int(self.annotated.shape[0]), int(self.annotated.shape[1])

    def problem(self, grid_shape: tuple[int, int] | None = None) -> str | None:
        """What is wrong with the arrays (shapes, dtypes), or ``None`` when nothing is."""
        shape = tuple(grid_shape) if grid_shape is not None else tuple(self.annotated.shape)
        expected = {
            "annotated": (shape, "b"),
            "novelty": (shape, "f"),
            "gradient": ((*shape, 2), "f"),
            "mission": (shape, "iu"),
        }
        for name, (want, kinds) in expected.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.ndim != len(want) or tuple(a.shape) != want:
                got = tuple(a.shape) if isinstance(a, np.ndarray) else type(a).__name__
                return f"{name}: expected an array of shape {want}, got {got}"
            if a.dtype.kind not in kinds:
                return f"{name}: unexpected dtype {a.dtype}"
        if self.overview is not None:
            o = self.overview
            if not isinstance(o, np.ndarray) or o.shape != shape or o.dtype.kind != "f":
                got = tuple(o.shape) if isinstance(o, np.ndarray) else type(o).__name__
                return f"overview: expected a float array of shape {shape}, got {got}"
            if np.isinf(o).any():
                return "overview: infinite values"
        if (self.mission < 0).any():
            return "mission: negative mission numbers"
        if np.isinf(self.novelty).any():
            return "novelty: infinite values"
        return None

    def copy(
        self,
        *,
        annotated: np.ndarray | None = None,
        overview: np.ndarray | None = None,
        readonly: bool = False,
    ) -> MissionMemory:
        """A deep copy (with ``annotated`` and ``overview`` replaced where given),
        optionally read-only."""
        arrays = {name: np.array(getattr(self, name)) for name in self.FIELDS}
        if annotated is not None:
            arrays["annotated"] = np.array(annotated, dtype=bool)
        kept = self.overview if overview is None else overview
        if kept is not None:
            arrays["overview"] = np.array(kept, dtype=np.float64)
        if readonly:
            for a in arrays.values():
                a.setflags(write=False)
        return MissionMemory(**arrays)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by field name, for ``numpy.savez``: the four, and ``overview``
        where there is one."""
        out = {name: getattr(self, name) for name in self.FIELDS}
        if self.overview is not None:
            out["overview"] = self.overview
        return out

    #: ``threshold_units(novelty, (alpha, beta))``: ``(D - alpha) / (beta - alpha)``,
    #: with ``beta == alpha`` the scale taken as 1 (so ``D - alpha``). The one
    #: conversion (``novelmap.mission.calibration.threshold_units``), for plugins too: ``ipp``
    #: measures its novelty with it.
    threshold_units = staticmethod(threshold_units)


@dataclass(frozen=True, eq=False)
class MissionSpec:
    """What a planner is told when a mission starts.

    ``energy`` is the number of cell moves allowed; the start cell is home.
    ``thresholds`` are ``(alpha, beta)`` from calibration, or ``None`` without
    a model. ``cell_novelty`` (rows, cols) is the mean novelty of every cell
    under the current model; only planners with ``uses_map_novelty = True``
    (the oracle) receive it. ``memory`` is what earlier missions annotated and
    observed (``MissionMemory``, read-only); the pipeline always fills it
    (empty in mission 1); ``None`` (planners driven outside the pipeline)
    means nothing is known.
    """

    grid_shape: tuple[int, int]
    start: Cell
    energy: int
    mission: int = 1
    thresholds: tuple[float, float] | None = None
    cell_novelty: np.ndarray | None = None
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    memory: MissionMemory | None = None


class Planner(ABC):
    """An online planner: ``reset`` per mission, then ``step`` per observation.

    ``step`` returns the next cell, a 4-neighbour of the current one, or
    ``None`` when the mission is over, which is allowed only at home. The
    planner must never leave the grid or spend more than ``spec.energy`` moves,
    and must always keep enough energy to get home. The pipeline checks all of
    this and raises if a planner breaks a rule.
    """

    #: What the loop and the summaries read of the planner.
    tags: PlannerTags = PlannerTags()
    requires_novelty = _legacy_flag("requires_novelty", "Deprecated: ``tags.requires_novelty``.")
    uses_map_novelty = _legacy_flag("uses_map_novelty", "Deprecated: ``tags.uses_map_novelty``.")
    role = _legacy_flag("role", "Deprecated: ``tags.role``.")

    @abstractmethod
    def reset(self, spec: MissionSpec) -> None:
        """Start a mission. State that must survive missions (e.g. where a
        lawnmower stopped) stays on the planner between calls."""

    @abstractmethod
    def step(self, observation: Observation) -> Cell | None:
        """Return the next cell to fly to, or ``None`` to end the mission at home."""

    def state_dict(self) -> dict:
        """JSON-able state that must survive missions (e.g. where a sweep stopped).

        The pipeline stores it after every mission so that an interrupted run
        resumes with the planner where it was. Stateless planners keep ``{}``.
        """
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore what ``state_dict`` returned."""
        if state:
            raise ValueError(f"{type(self).__name__} keeps no state, but was given {state!r}")


@dataclass(frozen=True)
class AcquisitionTags:
    """What an acquisition rule reads, in one place (scikit-learn's estimator tags).

    The mission loop reads the tags, never the rule's other attributes.
    """

    #: The rule ranks cells by the trained segmenter (its probabilities or
    #: features). Before the first model (mission 1) the loop does not call such
    #: a rule: it spreads the budget evenly along the candidates instead.
    needs_model: bool = False
    #: ``"control"`` for a rule blind to every signal (random selection), so that
    #: summaries can tell rule from chance; else ``None``.
    role: str | None = None
    #: The rule values each cell on its own (:meth:`AcquisitionRule.cell_values`),
    #: so a planner that sees the whole map can plan on that value
    #: (``missions.plan_on: acquisition``). Rules that value a batch as a whole
    #: (core-set, BADGE) have no value per cell.
    cell_values: bool = False


@dataclass(frozen=True, eq=False)
class Candidates:
    """The cells an acquisition rule chooses among, and what may be known of them.

    ``cells`` are distinct, in the order the drone first flew them (or, when a
    mission's candidates are the whole survey, in row-major order).
    ``novelty`` is each cell's novelty in threshold units of the mission that
    observed it (``(D - alpha) / (beta - alpha)``, NaN where no finite
    reading was made this mission), or ``None`` when the mission flew without
    a model. ``segmenter`` is the model trained on ``pool_cells``, ``None``
    before the first training. The candidates' labels are not here: they are
    what annotation will reveal.
    """

    cells: tuple[Cell, ...]
    novelty: np.ndarray | None
    pool_cells: tuple[Cell, ...]
    segmenter: Segmenter | None
    n_classes: int
    ignore_index: int
    grid_shape: tuple[int, int]
    mission: int
    #: ``read_images(cells)``: the images ``(N, H, W, C)`` of any survey cells.
    read_images: Callable[[Sequence[Cell]], np.ndarray]
    #: ``read_pool_labels()``: the labels ``(N, H, W)`` of ``pool_cells``.
    read_pool_labels: Callable[[], np.ndarray]
    #: What labelling each candidate will cost as far as is known before it is
    #: labelled (``missions.annotation_cost.per_cell``; the boundary part is what
    #: annotation reveals), read-only; None where the caller gave none (uniform).
    costs: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.cells)

    def images(self) -> np.ndarray:
        """The candidates' images ``(N, H, W, C)``, read on demand."""
        return self.read_images(self.cells)

    def pool_images(self) -> np.ndarray:
        """The labelled pool's images, in the order of ``pool_cells``."""
        return self.read_images(self.pool_cells)

    def pool_labels(self) -> np.ndarray:
        """The labelled pool's labels ``(N, H, W)``, in the order of ``pool_cells``."""
        return self.read_pool_labels()


class AcquisitionRule(ABC):
    """Decides which candidate cells are annotated when the budget allows only some.

    ``select`` is called once per mission, only when there are more candidates
    than ``budget`` (so ``1 <= budget < len(candidates)``), and returns the
    indices into ``candidates.cells`` of exactly ``budget`` distinct cells. The
    loop annotates them in flown order, whatever order they come in. Every
    random choice draws from ``rng``. The loop checks the answer and raises if
    a rule breaks a rule.
    """

    tags: AcquisitionTags = AcquisitionTags()

    @abstractmethod
    def select(
        self, candidates: Candidates, budget: int, *, rng: np.random.Generator
    ) -> Sequence[int]:
        """Indices of the ``budget`` candidates to annotate."""

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """What annotating each candidate is worth, one float per cell in the order of
        ``candidates.cells`` (higher is worth more; NaN where unknown). Only rules
        tagged ``cell_values=True`` have it; the loop asks it only with a model."""
        raise NotImplementedError(f"{type(self).__name__} has no value per cell")


#: Each interface's tags type; the fields of the first three are the attributes
#: the tags replaced (still read, with a ``DeprecationWarning``, for one release).
TAGS: dict[type, type] = {}


def plugin_tags(plugin: object):
    """The tags of ``plugin`` (a ``PlannerTags``, ``NoveltyTags``, ``SegmenterTags`` or
    ``AcquisitionTags``), the one way the loop reads what a plugin is.

    A plugin written before the tags, that sets ``requires_novelty``,
    ``uses_map_novelty``, ``role`` or ``pretrain_on`` itself (on its class or its
    instance), still gets what it set, with a ``DeprecationWarning``; set ``tags``
    instead. A ``tags`` that is not the interface's type is a ``TypeError``.
    """
    import dataclasses
    import warnings

    interface = next((i for i in TAGS if isinstance(plugin, i)), None)
    if interface is None:
        raise TypeError(f"{type(plugin).__name__} implements none of the plugin interfaces")
    kind = TAGS[interface]
    tags = plugin.tags
    if not isinstance(tags, kind):
        raise TypeError(f"tags is {type(tags).__name__}; expected novelmap.api.{kind.__name__}")
    legacy = {}
    for f in dataclasses.fields(kind):
        if not isinstance(getattr(interface, f.name, None), property):
            continue  # not an attribute a tag replaced
        stored = plugin.__dict__.get(_LEGACY_PREFIX + f.name, _UNSET)
        if stored is not _UNSET:
            legacy[f.name] = stored
            continue
        for cls in type(plugin).__mro__:
            if cls is interface:
                break
            if f.name in vars(cls) and not isinstance(vars(cls)[f.name], property):
                legacy[f.name] = vars(cls)[f.name]
                break
    if not legacy:
        return tags
    warnings.warn(
        f"{type(plugin).__name__} sets {', '.join(sorted(legacy))} itself; these are now "
        f"fields of {kind.__name__}: set tags = {kind.__name__}(...) instead (the old "
        "attributes stop being read in the next release)",
        DeprecationWarning,
        stacklevel=2,
    )
    return dataclasses.replace(tags, **legacy)


@dataclass(frozen=True)
class PluginKind:
    """One kind of plugin: the one place that names it (the registry, the config, the
    CLI and the conformance kit read ``PLUGIN_KINDS``; ``plugin_kind`` looks one up)."""

    #: As the registry, the config's section and ``novelmap plugins --kind`` say it.
    name: str
    #: What its factories build.
    interface: type
    #: Its registration hook in ``novelmap.hookspecs``.
    hook: str


PLUGIN_KINDS: tuple[PluginKind, ...] = (
    PluginKind("world", WorldSource, "novelmap_register_worlds"),
    PluginKind("segmenter", Segmenter, "novelmap_register_segmenters"),
    PluginKind("novelty", NoveltyEstimator, "novelmap_register_novelty"),
    PluginKind("planner", Planner, "novelmap_register_planners"),
    PluginKind("acquisition", AcquisitionRule, "novelmap_register_acquisition"),
)
KINDS: tuple[str, ...] = tuple(k.name for k in PLUGIN_KINDS)
TAGS.update(
    {
        Segmenter: SegmenterTags,
        NoveltyEstimator: NoveltyTags,
        Planner: PlannerTags,
        AcquisitionRule: AcquisitionTags,
    }
)


def plugin_kind(name: str) -> PluginKind:
    """The entry of ``PLUGIN_KINDS`` called ``name``; a ``ValueError`` listing ``KINDS``
    for any other name."""
    for kind in PLUGIN_KINDS:
        if kind.name == name:
            return kind
    raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {name!r}")
