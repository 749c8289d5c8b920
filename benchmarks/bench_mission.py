"""``mission``: whole mission cycles of the default pipeline, phase by phase.

Runs ``novelmap.run`` on the default config (synthetic world of 24 x 24
cells, ``fcn``, ``knn``, ``ipp``) with 2 missions, and reads the pipeline's
own phase timings from each record (``seconds``: fly, train, refit,
evaluate). Mission 1 is flown by the bootstrap lawnmower without a model, so
its fly phase is only the camera; mission 2 flies ``ipp`` with kNN scoring of
every image. ``setup_s`` is the rest of the wall time: world generation,
plugin set-up and writing results. The baseline of the ratios is mission 2's
training phase, which dominates a cycle.
"""

from __future__ import annotations

import tempfile
import time

from common import ratio

import novelmap

PHASES = ("fly", "train", "refit", "evaluate")


def cases(options) -> list[dict]:
    if options.quick:
        return [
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
    return [grid_case(text) for text in options.mission_grids.split(",") if text.strip()]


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
        }
        for r in records
    ]


def run(case: dict, options) -> dict:
    records, wall = run_config(case["missions"], case["overrides"], options.threads)
    cols, rows = (int(v) for v in case.get("grid", "24x24").split("x"))
    table = phase_table(records, cols * rows)
    phases_total = sum(row[f"{p}_s"] for row in table for p in PHASES)
    base = table[-1]["train_s"]
    for row in table:
        row["cycle_s"] = sum(row[f"{p}_s"] for p in PHASES)
        row["cycle_vs_train"] = ratio(row["cycle_s"], base)
    for row in table:
        # The measure: how much of a cycle the whole-map evaluation takes.
        row["evaluate_share"] = ratio(row["evaluate_s"], row["cycle_s"])
        row["evaluate_per_cell_ms"] = 1000 * row["evaluate_s"] / row["cells"]
    return {
        "grid": case.get("grid", "24x24"),
        "missions": table,
        "run_wall_s": wall,
        "setup_s": wall - phases_total,
    }


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    parts = [
        f"m{m['mission']} ({m['planner']}, {m['labelled_images']} cells): "
        + ", ".join(f"{p} {m[f'{p}_s']:.1f}s" for p in PHASES)
        + f", mIoU {m['miou']:.3f}, evaluate {m['evaluate_share']:.0%} of the cycle"
        for m in row["missions"]
    ]
    return (
        f"{row['grid']}: "
        + "; ".join(parts)
        + f"; setup {row['setup_s']:.1f}s, peak {row['peak_rss_mb']:.0f} MiB"
    )
