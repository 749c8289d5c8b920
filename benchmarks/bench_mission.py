"""``mission``: whole mission cycles of the default pipeline, phase by phase.

Runs ``novelmap.run`` on the default config (synthetic world of 24 x 24
cells, ``fcn``, ``knn``, ``ipp``) with 2 missions, and reads the pipeline's
own phase timings from each record (``seconds``: fly, train, refit,
evaluate). Mission 1 is flown by the bootstrap lawnmower without a model, so
its fly phase is only the camera; mission 2 flies ``ipp`` with kNN scoring of
every image. ``setup_s`` is the rest of the wall time: world generation,
plugin set-up and writing results. The baseline of ``cycle_vs_train`` is
mission 2's training phase, which dominates a cycle.

Segmenter variants (``--mission-segmenters``, default ``default``): each
grid runs once per named encoder variant, each (grid, variant) pair one case
in its own subprocess (see ``VARIANTS``):

* ``default``: the config as it is, the ``fcn`` trained from scratch;
* ``frozen``: the encoder pretrained self-supervised (``contrastive``) on the
  calibration map's cells before mission 1, then frozen (``freeze:
  encoder``): fits train the head only;
* ``finetuned``: the same pretraining, then every layer trains;
* ``sampled``, ``sampled10``: not segmenter variants but evaluation ones: mIoU on
  the fixed quarter (a tenth) of the cells ``evaluation.sample: 0.25`` (``0.1``)
  draws (issue 28). Their models
  and flights are the default's (the evaluation feeds nothing back), so
  ``miou_error`` (its mIoU minus the default's, the full map's) is the error of
  the subsample, set beside the bound the record carries (``miou_bound``).

A pretrained variant pretrains into a fresh, empty ``pretrain_cache_dir``
inside its case, so the pretraining is really done and timed (a user cache
such as ``~/.cache`` is never read). Its time is the record's
``seconds["pretrain"]`` (mission 1 only), reported as ``pretrain_s`` and
kept out of ``cycle_s`` and ``setup_s``: it is paid once per run, not per
cycle. The baseline of the variants is the ``default`` variant's cycle of the
same mission and grid *in the same benchmark invocation*: ``combine`` (called
by ``run.py`` once every case has run) adds ``cycle_vs_default`` to each
mission and ``pretrain_vs_default_cycle`` (pretraining over the default's
mission-1 cycle); on a shared, noisy machine a ratio to a run minutes apart
is worth far more than one to a figure from another day. Without a
``default`` case of the grid these ratios are None.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from common import ratio

PHASES = ("fly", "train", "refit", "evaluate")

#: ``--mission-segmenters`` names and the overrides each adds to the case's.
VARIANTS: dict[str, list[str]] = {
    "default": [],
    "frozen": [
        "segmenter.params.pretrain_objective=contrastive",
        "segmenter.params.freeze=encoder",
    ],
    "finetuned": ["segmenter.params.pretrain_objective=contrastive"],
    "sampled": ["evaluation.sample=0.25"],
    "sampled10": ["evaluation.sample=0.1"],
}
#: The baseline variant of ``cycle_vs_default``.
BASELINE = "default"
#: Extra overrides of a pretrained variant under ``--quick``.
QUICK_PRETRAIN = [
    "segmenter.params.pretrain_steps=2",
    "segmenter.params.pretrain_batch_size=4",
]


def variant_names(text: str) -> list[str]:
    """The names of a ``--mission-segmenters`` value, in order, without repeats; an
    unknown name is an ``argparse.ArgumentTypeError`` that lists the known ones."""
    names = list(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        what = f"unknown segmenter variant(s) {', '.join(unknown)}" if unknown else "no variant"
        raise argparse.ArgumentTypeError(f"{what}; known: {', '.join(VARIANTS)}")
    return names


def pretrains(variant: str) -> bool:
    return any(o.startswith("segmenter.params.pretrain_objective=") for o in VARIANTS[variant])


def cases(options) -> list[dict]:
    if options.quick:
        grids = [
            {
                "missions": 2,
                "overrides": [
                    "world.params.height=512",
                    "world.params.width=512",
                    "missions.energy=6",
                    "segmenter.params.max_steps=2",
                    "segmenter.params.epochs=1",
                ],
                "grid": "4x4",
            }
        ]
    else:
        grids = [grid_case(text) for text in options.mission_grids.split(",") if text.strip()]
    variants = variant_names(getattr(options, "mission_segmenters", BASELINE))
    return [with_variant(g, v, options.quick) for g in grids for v in variants]


def with_variant(case: dict, variant: str, quick: bool) -> dict:
    """``case`` for segmenter ``variant``; the ``default`` case is ``case`` as it was."""
    if variant == BASELINE:
        return case
    extra = VARIANTS[variant] + (QUICK_PRETRAIN if quick and pretrains(variant) else [])
    return {**case, "overrides": case["overrides"] + extra, "variant": variant}


def grid_case(text: str) -> dict:
    """A 2-mission case on a synthetic world of ``COLSxROWS`` cells of 128 px."""
    cols, rows = (int(v) for v in text.strip().lower().split("x"))
    overrides = (
        []
        if (cols, rows) == (24, 24)
        else [
            f"world.params.height={rows * 128}",
            f"world.params.width={cols * 128}",
        ]
    )
    return {"missions": 2, "overrides": overrides, "grid": f"{cols}x{rows}"}


def run_config(missions: int, overrides: list[str], threads: int) -> tuple[list[dict], float]:
    """Records of a fresh run in a temporary directory, and its wall time."""
    import novelmap  # here, so that run.py's option parsing does not import it

    config = {"missions": {"count": missions}, "threads": threads, "output": {"save_maps": True}}
    with tempfile.TemporaryDirectory(prefix="novelmap-bench-run-") as out:
        t0 = time.perf_counter()
        result = novelmap.run(config, out=out, overrides=overrides, fresh=True)
        return result.records, time.perf_counter() - t0


def phase_table(records: list[dict], cells: int) -> list[dict]:
    return [
        {
            "mission": r["mission"],
            "cells": cells,
            "planner": r["planner"],
            "labelled_images": r["labelled_images"],
            "miou": r["miou"],
            **{f"{p}_s": r["seconds"][p] for p in PHASES},
            "pretrain_s": r["seconds"].get("pretrain"),  # mission 1 of a pretraining variant
            "miou_bound": (r.get("evaluation_sample") or {}).get("miou_bound"),
        }
        for r in records
    ]


def run(case: dict, options) -> dict:
    variant = case.get("variant", BASELINE)
    with tempfile.TemporaryDirectory(prefix="novelmap-bench-pretrain-") as cache:
        # A fresh cache: pretraining is done and timed, never read from a user's cache.
        overrides = case["overrides"]
        if pretrains(variant):
            overrides = [*overrides, f"segmenter.params.pretrain_cache_dir={cache}"]
        records, wall = run_config(case["missions"], overrides, options.threads)
    cols, rows = (int(v) for v in case.get("grid", "24x24").split("x"))
    table = phase_table(records, cols * rows)
    phases_total = sum(row[f"{p}_s"] for row in table for p in PHASES)
    pretrain = [row["pretrain_s"] for row in table if row["pretrain_s"] is not None]
    pretrain_s = sum(pretrain) if pretrain else None
    base = table[-1]["train_s"]
    for row in table:
        row["cycle_s"] = sum(row[f"{p}_s"] for p in PHASES)  # pretraining is not in a cycle
        row["cycle_vs_train"] = ratio(row["cycle_s"], base)
    for row in table:
        # The measure: how much of a cycle the whole-map evaluation takes.
        row["evaluate_share"] = ratio(row["evaluate_s"], row["cycle_s"])
        row["evaluate_per_cell_ms"] = 1000 * row["evaluate_s"] / row["cells"]
    return {
        "grid": case.get("grid", "24x24"),
        "variant": variant,
        "missions": table,
        "pretrain_s": pretrain_s,
        "run_wall_s": wall,
        "setup_s": wall - phases_total - (pretrain_s or 0.0),
    }


def combine(rows: list[dict]) -> list[dict]:
    """``rows`` (every case of one invocation) with the ratios to the ``default`` variant
    of the same grid: ``cycle_vs_default`` of each mission (the same mission's cycle) and
    ``pretrain_vs_default_cycle`` (over the default's mission-1 cycle), per mission and
    per case. None where the grid has no ``default`` case that ran, or no pretraining."""
    defaults = {
        r["grid"]: {m["mission"]: m for m in r["missions"]}
        for r in rows
        if "error" not in r and r.get("variant", BASELINE) == BASELINE
    }
    for r in rows:
        if "error" in r:
            continue
        base = {n: m["cycle_s"] for n, m in defaults.get(r["grid"], {}).items()}
        first = base.get(1)
        for m in r["missions"]:
            m["cycle_vs_default"] = ratio(m["cycle_s"], base.get(m["mission"]))
            full = defaults.get(r["grid"], {}).get(m["mission"], {}).get("miou")
            both = full is not None and m["miou"] is not None
            m["miou_error"] = m["miou"] - full if both else None
            pretrain = m.get("pretrain_s")
            m["pretrain_vs_default_cycle"] = None if pretrain is None else ratio(pretrain, first)
        pretrain = r.get("pretrain_s")
        r["pretrain_vs_default_cycle"] = None if pretrain is None else ratio(pretrain, first)
    return rows


def combined_summary(rows: list[dict]) -> list[str]:
    """One line per case of a variant other than ``default``: its ratios to the default."""
    lines = []
    for r in rows:
        if "error" in r or r.get("variant", BASELINE) == BASELINE:
            continue
        cycles = ", ".join(
            f"m{m['mission']} x{_x(m.get('cycle_vs_default'))}" for m in r["missions"]
        )
        lines.append(
            f"{r['grid']} {r['variant']} vs default: cycle {cycles}; pretrain "
            f"{_s(r.get('pretrain_s'))} = x{_x(r.get('pretrain_vs_default_cycle'))} "
            "of default's mission-1 cycle"
        )
    return lines


def _x(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}s"


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    parts = [
        f"m{m['mission']} ({m['planner']}, {m['labelled_images']} cells): "
        + ", ".join(f"{p} {m[f'{p}_s']:.1f}s" for p in PHASES)
        + f", mIoU {m['miou']:.3f}, evaluate {m['evaluate_share']:.0%} of the cycle"
        for m in row["missions"]
    ]
    variant = row.get("variant", BASELINE)
    pretrain = "" if row.get("pretrain_s") is None else f"; pretrain {row['pretrain_s']:.1f}s"
    return (
        f"{row['grid']}{'' if variant == BASELINE else ' ' + variant}: "
        + "; ".join(parts)
        + pretrain
        + f"; setup {row['setup_s']:.1f}s, peak {row['peak_rss_mb']:.0f} MiB"
    )
