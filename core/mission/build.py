"""The run's components built from its config, and the state before mission 1."""

from __future__ import annotations

from typing import Any

from novelmap.config import PipelineConfig, PluginRef
from novelmap.errors import PluginError, UserError
from novelmap.geo.geo_output import survey_affine, survey_crs
from novelmap.geo.windowed import any_labelled
from novelmap.interfaces import MissionMemory, Segmenter, World, WorldInfo, plugin_tags
from novelmap.mission.base import Components, MissionState
from novelmap.mission.embedder import FrozenEmbeddings
from novelmap.mission.shared_forward import SharedForward
from novelmap.plugin_checks import check_world, guard, plugin_label
from novelmap.preflight import RunPlan
from novelmap.registry import Registry


def load_world(config: PipelineConfig, registry: Registry, plan: RunPlan) -> World:
    """The world of ``plan`` loaded and checked against what ``describe()`` announced."""
    world_label = plugin_label(registry.get("world", config.world.name))
    with guard(world_label, "load()"):
        world = plan.source.load()
    check_world(world, world_label)
    # A georeferencing the outputs could not use is found now, not after training.
    survey_affine(world)
    survey_crs(world)
    if not any_labelled(world.survey.labels, world.ignore_index):
        raise UserError(
            f"world: the {config.world.name} world's survey has no labelled pixel; "
            "the segmenter needs labels to train on"
        )
    if WorldInfo.of(world) != plan.info:
        raise PluginError(
            "load() gave other maps than describe() announced "
            f"({WorldInfo.of(world)} against {plan.info})",
            plugin=world_label,
        )
    return world


def check_plan_on_acquisition(config: PipelineConfig, planner, tags) -> None:
    """``missions.plan_on: acquisition`` needs a rule that values each cell and a planner
    that plans on a map of every cell; one line each, before anything is written."""
    problems = []
    if not tags.cell_values:
        problems.append(
            f"missions.plan_on: acquisition: the acquisition rule {config.acquisition.name!r} "
            "values a batch, not each cell (AcquisitionTags.cell_values is false); choose "
            "entropy, margin, bald or class_balance, or plan_on: novelty"
        )
    # With a pass at altitude every planner gets the rule's value in the overview's map.
    if not plugin_tags(planner).uses_map_novelty and config.missions.overview is None:
        problems.append(
            f"missions.plan_on: acquisition: the planner {config.planner.name!r} plans on what "
            "it observes, not on a map of every cell; only such planners (the oracle) can plan "
            "on the rule's value, or any planner on the overview's (missions.overview)"
        )
    if problems:
        raise UserError(*problems)


def build_components(
    config: PipelineConfig, registry: Registry, plan: RunPlan, world: World | None = None
) -> Components:
    """Load the world (unless given, as the service does) and build every plugin of the
    config, each checked for its tags; what the config asks and the world cannot give
    is one line, before anything is written."""
    world = world if world is not None else load_world(config, registry, plan)
    labels: dict[int, str] = {}

    def build(kind: str, ref, name: str | None = None) -> Any:
        spec = registry.get(kind, name or ref.name)
        label = plugin_label(spec)
        with guard(label, "building it"):
            obj = spec.build(ref.params if ref is not None else None)
        with guard(label, "its tags"):  # a tags of the wrong type is refused before any run
            plugin_tags(obj)
        labels[id(obj)] = label
        return obj

    segmenter = build("segmenter", config.segmenter)
    embedder = None
    if config.embedding.source == "frozen":
        params = {**config.segmenter.params, **config.embedding.params}
        embedder = build("segmenter", PluginRef(name=config.segmenter.name, params=params))
        labels[id(embedder)] += ", as the frozen embedder"
    estimator = build("novelty", config.novelty)
    # Once, before the estimator's first fit: the survey grid's shape.
    with guard(labels[id(estimator)], "prepare()"):
        estimator.prepare(plan.grid.shape)
    planner = build("planner", config.planner)
    bootstrap = build("planner", None, config.missions.bootstrap_planner)
    acquisition = build("acquisition", config.acquisition)
    if config.missions.plan_on == "acquisition":
        check_plan_on_acquisition(config, planner, plugin_tags(acquisition))
    check_pretrain_sources(config, world, plan, segmenter=segmenter, embedding=embedder)
    shared = SharedForward(segmenter)
    return Components(
        config=config,
        world=world,
        grid=plan.grid,
        calibration_grid=plan.calibration_grid,
        test_grid=plan.test_grid,
        segmenter=segmenter,
        # What the evaluation predicts with: passes through, except in the survey
        # pass, where prediction and embedding share one forward pass per batch.
        shared=shared,
        seen=shared if embedder is None else FrozenEmbeddings(shared, embedder),
        estimator=estimator,
        planner=planner,
        bootstrap=bootstrap,
        acquisition=acquisition,
        labels=labels,
        embedder=embedder,
    )


def check_pretrain_sources(
    config: PipelineConfig, world: World, plan: RunPlan, **models: Segmenter | None
) -> None:
    """One line where a model (by its config section) pretrains on a calibration map
    that the world does not have."""
    for section, model in models.items():
        if (
            model is not None
            and plugin_tags(model).pretrain_on == "calibration"
            and (world.calibration is None or plan.calibration_grid is None)
        ):
            raise UserError(
                f"{section}: pretraining on the calibration map, but the {config.world.name} "
                "world has none; give it one or choose another pretrain source"
            )


def initial_state(components: Components) -> MissionState:
    """The state before mission 1: an empty pool and memory, no model; pretraining
    (``SegmenterTags.pretrain_on``) pending where the segmenter asks for it, and the
    frozen embedder's fit where there is one."""
    wanted = plugin_tags(components.segmenter).pretrain_on
    return MissionState(
        memory=MissionMemory.empty(components.grid.shape),
        pretrain_pending=wanted in ("calibration", "survey", "own"),
        embedder_pending=components.embedder is not None,
    )
