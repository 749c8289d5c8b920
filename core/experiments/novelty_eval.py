"""How well each novelty estimator tells cells of an unseen class from seen ones.

The protocol (``novelmap novelty-eval``):

1. pick a held-out class (default: the rarest class of the survey map that
   is the majority class of at least three cells);
2. the pool is ``pool_size`` cells drawn with the run's seed from the cells
   that hold no pixel of that class, so the segmenter and the estimators
   never see it;
3. train the segmenter on the pool and fit every estimator on it;
4. score every other cell of the survey map. A cell is **novel** (positive)
   when the held-out class is its majority class, **seen** when it holds none
   of it; cells in between are ambiguous and left out (their count is
   reported);
5. report AUROC, AUPR and FPR at 95 % TPR of the cell novelty (the heatmap
   mean), per estimator.

An estimator is named as a novelty plugin, optionally with the segmenter
layer it embeds: ``knn@conv5_1`` is ``knn`` with ``layer: conv5_1``, so
layers are compared on one trained segmenter. :func:`evaluate_novelty_seeds`
repeats the protocol for several seeds (pool draw and training) and
summarises each estimator over them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.config import PipelineConfig
from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import LabelledPool, plugin_tags
from novelmap.mission.embedder import FrozenEmbeddings
from novelmap.mission.learn import pretrain_and_fit
from novelmap.mission.metrics import aupr, auroc, fpr_at_tpr
from novelmap.mission.scoring import score_map
from novelmap.mission.seeding import derive_rng, derive_seed
from novelmap.registry import PluginSpec, Registry, get_registry
from novelmap.rundir.results import json_safe, write_json, write_text

MIN_NOVEL_CELLS = 3


def class_fractions(
    grid: Grid, labels: np.ndarray, n_classes: int, ignore_index: int
) -> np.ndarray:
    """``(rows, cols, n_classes)`` share of each class among a cell's labelled pixels."""
    out = np.zeros(grid.shape + (n_classes,), dtype=np.float64)
    for cell in grid.cells():
        y0, y1, x0, x1 = grid.window(cell)
        lab = labels[y0:y1, x0:x1]
        lab = lab[lab != ignore_index]
        if lab.size:
            out[cell] = np.bincount(lab.ravel(), minlength=n_classes)[:n_classes] / lab.size
    return out


def parse_estimator(
    spec: str, registry: Registry, config: PipelineConfig, seed_param: int | None = None
) -> tuple[PluginSpec, dict]:
    """``name`` or ``name@layer`` -> the novelty plugin and the params to build it with.

    The config's own novelty plugin keeps its configured params; ``@layer``
    overrides the ``layer`` parameter, which the plugin must have.
    ``seed_param`` given, a plugin with a ``seed`` parameter (the random
    control's field) gets it.
    """
    name, _, layer = spec.partition("@")
    plugin = registry.get("novelty", name, where="--estimators")
    params = dict(config.novelty.params) if name == config.novelty.name else {}
    if seed_param is not None and "seed" in plugin.params.model_fields:
        params["seed"] = seed_param
    if layer:
        if "layer" not in plugin.params.model_fields:
            raise UserError(
                f"--estimators: {spec!r}: novelty plugin {name!r} has no 'layer' parameter"
            )
        params["layer"] = layer
    return plugin, params


def evaluate_novelty(
    config: PipelineConfig,
    estimators: list[str],
    held_out: str | None = None,
    pool_size: int = 200,
    registry: Registry | None = None,
    seed_params: bool = False,
) -> dict[str, Any]:
    """Run the protocol of the module docstring; returns a JSON-able report.

    ``seed_params``: estimators with a ``seed`` parameter get ``config.seed``.
    """
    registry = registry or get_registry()
    seed_param = config.seed if seed_params else None
    # Every spec is checked before the world is painted and the segmenter trained.
    specs = [(name, *parse_estimator(name, registry, config, seed_param)) for name in estimators]
    world = registry.build("world", config.world.name, config.world.params).load()
    m = config.missions
    grid = Grid.for_map(
        *world.survey.shape, cell_size=m.cell_size, border=m.border, margin=m.margin
    )
    frac = class_fractions(grid, world.survey.labels, world.n_classes, world.ignore_index)
    if held_out is None:
        # The rarest class that still dominates a few cells, so novel cells exist.
        majority_cells = np.bincount(frac.argmax(axis=2).ravel(), minlength=world.n_classes)
        share = frac.sum(axis=(0, 1))
        share[majority_cells < MIN_NOVEL_CELLS] = np.inf
        if not np.isfinite(share).any():
            raise UserError(f"no class is the majority of {MIN_NOVEL_CELLS} cells; pass --held-out")
        k = int(np.argmin(share))
    elif held_out in world.class_names:
        k = world.class_names.index(held_out)
    else:
        raise UserError(
            f"--held-out: unknown class {held_out!r}; the world's classes are {', '.join(world.class_names)}"
        )
    clean = [c for c in grid.cells() if frac[c][k] == 0]
    if len(clean) < 2:
        raise UserError(f"held-out class {world.class_names[k]!r} is in nearly every cell")
    if pool_size < 1:
        raise UserError(f"--pool {pool_size}: the pool needs at least one cell")
    if pool_size >= len(clean):
        # Every cell without the class would be in the pool: none left to test "seen" on.
        raise UserError(
            f"--pool {pool_size}: the survey has {len(clean)} cells without the held-out "
            f"class {world.class_names[k]!r} and the pool must leave some out to test on; "
            f"choose --pool {max(1, len(clean) // 2)} or so (at most {len(clean) - 1})"
        )
    rng = derive_rng(config.seed, 0, "bootstrap")
    chosen = rng.choice(len(clean), size=min(pool_size, len(clean)), replace=False)
    pool_cells = [clean[i] for i in sorted(chosen)]
    pool = LabelledPool(
        cells=tuple(pool_cells),
        images=grid.stack_images(world.survey, pool_cells),
        labels=grid.stack_labels(world.survey, pool_cells, world.ignore_index),
    )
    t0 = time.perf_counter()
    models = {"segmenter": config.segmenter.params}
    if config.embedding.source == "frozen":  # as the pipeline does (novelmap.mission.embedder)
        models["embedder"] = {**config.segmenter.params, **config.embedding.params}
    built = {k: registry.build("segmenter", config.segmenter.name, p) for k, p in models.items()}
    for model in built.values():  # refused before any model trains
        if plugin_tags(model).pretrain_on == "calibration" and world.calibration is None:
            raise UserError("segmenter: pretraining on the calibration map, but the world has none")
    cgrid = None
    if world.calibration is not None:
        cgrid = Grid.for_map(
            *world.calibration.shape, cell_size=m.cell_size, border=m.border, margin=m.margin
        )
    for purpose, model in built.items():
        seed = derive_seed(config.seed, 0, purpose)
        pretrain_and_fit(model, None, world, (grid, cgrid), pool, seed)
    segmenter = built["segmenter"]
    if "embedder" in built:
        segmenter = FrozenEmbeddings(segmenter, built["embedder"])
    train_s = time.perf_counter() - t0

    in_pool = np.zeros(grid.shape, dtype=bool)
    for c in pool_cells:
        in_pool[c] = True
    majority = frac.argmax(axis=2)
    has_labels = frac.sum(axis=2) > 0
    novel = has_labels & (majority == k) & ~in_pool
    seen = has_labels & (frac[..., k] == 0) & ~in_pool
    if not novel.any():
        raise UserError(f"no cell has {world.class_names[k]!r} as its majority class")
    if not seen.any():  # the cells left out all hold a little of the class
        raise UserError(
            f"--pool {pool_size}: no cell outside the pool is free of {world.class_names[k]!r}; "
            "choose a smaller --pool"
        )

    rows = []
    for name, plugin, params in specs:
        estimator = plugin.build(params)
        t0 = time.perf_counter()
        estimator.prepare(grid.shape)  # as the pipeline does, once before the first fit
        estimator.fit(pool, segmenter, seed=derive_seed(config.seed, 0, "novelty"))
        fit_s = time.perf_counter() - t0
        _, cell_novelty = score_map(estimator, grid, world.survey, config.evaluation.batch_size)
        scores = np.r_[cell_novelty[novel], cell_novelty[seen]]
        truth = np.r_[np.ones(novel.sum(), bool), np.zeros(seen.sum(), bool)]
        rows.append(
            {
                "estimator": name,
                "auroc": auroc(scores, truth),
                "aupr": aupr(scores, truth),
                "fpr95": fpr_at_tpr(scores, truth, 0.95),
                "fit_seconds": fit_s,
            }
        )
    return {
        "world": config.world.name,
        "segmenter": config.segmenter.name,
        "held_out_class": world.class_names[k],
        "pool_cells": len(pool_cells),
        "novel_cells": int(novel.sum()),
        "seen_cells": int(seen.sum()),
        "ambiguous_cells": int((has_labels & ~in_pool).sum() - novel.sum() - seen.sum()),
        "segmenter_train_seconds": train_s,
        "seed": config.seed,
        "results": rows,
    }


def evaluate_novelty_seeds(
    config: PipelineConfig,
    estimators: list[str],
    seeds: list[int],
    held_out: str | None = None,
    pool_size: int = 200,
    registry: Registry | None = None,
) -> dict[str, Any]:
    """The protocol once per seed, with a summary per estimator.

    Each seed replaces ``config.seed`` (pool draw, training, fits) and the
    ``seed`` parameter of estimators that have one, so the random control
    draws a new field per seed and its summary is over fields.
    """
    if not seeds:
        raise UserError("--seeds: expected at least one seed")
    reports = [
        evaluate_novelty(
            config.model_copy(update={"seed": seed}),
            estimators,
            held_out,
            pool_size,
            registry,
            seed_params=True,
        )
        for seed in seeds
    ]
    summary = []
    for i, name in enumerate(estimators):
        values = {m: np.array([r["results"][i][m] for r in reports]) for m in METRICS}
        row: dict[str, Any] = {"estimator": name}
        for metric, v in values.items():
            row[metric] = {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
        summary.append(row)
    return {
        "world": reports[0]["world"],
        "segmenter": reports[0]["segmenter"],
        "held_out_class": reports[0]["held_out_class"],
        "seeds": list(seeds),
        "summary": summary,
        "runs": reports,
    }


#: The metrics of a report row, in table order.
METRICS = ("auroc", "aupr", "fpr95")


def seeds_markdown(report: dict[str, Any]) -> str:
    """Summary table (mean and range over seeds) followed by each seed's table."""
    seeds = report["seeds"]
    lines = [
        f"Held-out class **{report['held_out_class']}**; seeds {', '.join(map(str, seeds))} "
        "(pool draw and segmenter training). Mean over seeds, range in brackets.",
        "",
        "| estimator | AUROC | AUPR | FPR@95%TPR |",
        "|---|---|---|---|",
    ]
    for row in report["summary"]:
        cells = [
            f"{row[m]['mean']:.3f} [{row[m]['min']:.3f}, {row[m]['max']:.3f}]" for m in METRICS
        ]
        lines.append(f"| {row['estimator']} | " + " | ".join(cells) + " |")
    for seed, run in zip(seeds, report["runs"], strict=True):
        lines += ["", f"### Seed {seed}", "", report_markdown(run).rstrip("\n")]
    return "\n".join(lines) + "\n"


def report_markdown(report: dict[str, Any]) -> str:
    lines = [
        f"Held-out class **{report['held_out_class']}**; pool of {report['pool_cells']} cells "
        f"without it; {report['novel_cells']} novel cells (majority {report['held_out_class']}) "
        f"against {report['seen_cells']} seen cells; {report['ambiguous_cells']} mixed cells left out.",
        "",
        "| estimator | AUROC | AUPR | FPR@95%TPR |",
        "|---|---|---|---|",
    ]
    for r in report["results"]:
        lines.append(
            f"| {r['estimator']} | {r['auroc']:.3f} | {r['aupr']:.3f} | {r['fpr95']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def save_report(report: dict[str, Any], out_dir: str | Path) -> Path:
    """``novelty_eval.json`` and ``.md`` of a one-seed or a several-seed report."""
    out = Path(out_dir)
    markdown = seeds_markdown(report) if "seeds" in report else report_markdown(report)
    write_json(out / "novelty_eval.json", json_safe(report))
    write_text(out / "novelty_eval.md", markdown)
    return out
