"""Statistics of a matrix over seeds: ``summary.csv`` and ``summary.md`` in the matrix directory.

A **method** is one cell of the matrix's axes other than the replicate axes
(``seed`` and every key ending in ``.seed``, e.g. ``world.params.seed``); its
complete runs are the replicates the statistics pool. Incomplete and failed
runs are counted but left out. Definitions (per run, then mean and 95 %
Student-t confidence interval over a method's runs; one run has no interval):

* **mIoU after mission k**: the record's ``miou``; likewise the labelled images.
* **Images to target**: ``labelled_images`` of the first mission whose mIoU
  reaches the target (no interpolation between missions). A method reaches
  the target only if every one of its runs does; otherwise the table says in
  how many runs it was reached. **vs best lawnmower**: the method's mean
  divided by that of the lawnmower method (planner name containing
  ``lawnmower``) that needs the fewest images; below 1 means fewer images.
* **AUC**: the area under the piecewise-linear curve of mIoU against labelled
  images, over the range of labelled images *every* complete run of the
  matrix covers (from the largest first-mission count to the smallest
  last-mission count), divided by that range's width. It is the mean mIoU over
  a common budget, so methods that collect more images per mission gain
  nothing from the wider range they span.
* **High-novelty cells caught**: for missions k >= 2, the cells whose novelty
  under the model the mission flew with (``missions/k-1/maps.npz``
  ``cell_novelty``) is above that model's beta (record k-1); the share of them
  annotated in mission k (``path.json`` ``collected``), summed over missions.
  **vs oracle**: a run's share divided by that of the oracle run whose config
  is the same except for the planner; needs the oracle in the matrix.
* **Class balance**: each class's share of the labelled pixels after the last
  mission (``pool_class_pixels``), and their entropy divided by log(number of
  classes): 1 is perfectly balanced, 0 is one class only.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from novelmap.errors import UserError
from novelmap.matrix import canonical, read_matrix_json, run_status
from novelmap.results import RunStore, write_text

CONFIDENCE = 0.95
ORACLE = "oracle"


# -- reading stored runs ---------------------------------------------------------------


@dataclass
class RunData:
    """One run directory as the statistics see it (read lazily, never written)."""

    name: str
    run_dir: Path
    assignment: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def status(self) -> str:
        return run_status(self.run_dir)

    @cached_property
    def config(self) -> dict[str, Any]:
        path = self.run_dir / "config.yaml"
        return yaml.safe_load(path.read_text()) if path.is_file() else {}

    @cached_property
    def records(self) -> list[dict[str, Any]]:
        return RunStore(self.run_dir).records()

    @property
    def planner(self) -> str:
        return str((self.config.get("planner") or {}).get("name", ""))

    def collected(self, mission: int) -> list[tuple[int, int]]:
        return [tuple(c) for c in RunStore(self.run_dir).read_path(mission)["collected"]]

    def maps_file(self, mission: int) -> Path:
        return RunStore(self.run_dir).mission_dir(mission) / "maps.npz"

    def cell_novelty(self, mission: int) -> np.ndarray | None:
        path = self.maps_file(mission)
        if not path.is_file():
            return None
        with np.load(path) as data:
            return data["cell_novelty"].astype(np.float64) if "cell_novelty" in data.files else None


def load_runs(matrix_dir: str | Path) -> tuple[dict[str, Any], list[RunData]]:
    """``matrix.json`` and the matrix's runs, in the order it lists them."""
    directory = Path(matrix_dir)
    meta = read_matrix_json(directory)
    runs = [
        RunData(r["name"], directory / r["name"], dict(r.get("assignment") or {}))
        for r in meta["runs"]
    ]
    return meta, runs


# -- methods --------------------------------------------------------------------------------


def is_replicate_key(key: str) -> bool:
    """Seeds repeat an experiment; every other axis defines a method."""
    return key == "seed" or key.endswith(".seed")


@dataclass
class Method:
    """The runs that differ only in their replicate axes."""

    label: str
    assignment: dict[str, Any]
    runs: list[RunData]  # complete runs
    incomplete: list[str]


def _short_keys(keys: Sequence[str]) -> dict[str, str]:
    short = {
        k: k.removesuffix(".name") if k.endswith(".name") else k.rsplit(".", 1)[-1] for k in keys
    }
    clashes = {s for s in short.values() if list(short.values()).count(s) > 1}
    return {k: (k if s in clashes else s) for k, s in short.items()}


def _text(value: Any) -> str:
    return value if isinstance(value, str) else canonical(value)


def group_methods(runs: Sequence[RunData]) -> list[Method]:
    """Methods in the order their first run appears."""
    keys = sorted({k for r in runs for k in r.assignment if not is_replicate_key(k)})
    short = _short_keys(keys)
    methods: dict[str, Method] = {}
    for run in runs:
        assignment = {k: v for k, v in run.assignment.items() if not is_replicate_key(k)}
        key = canonical(assignment)
        if key not in methods:
            label = (
                ", ".join(f"{short[k]}={_text(assignment[k])}" for k in sorted(assignment))
                or "base"
            )
            methods[key] = Method(label, assignment, [], [])
        target = methods[key].runs if run.status == "complete" else methods[key].incomplete
        target.append(run if run.status == "complete" else run.name)
    return list(methods.values())


# -- statistics --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A mean with its confidence interval (``None`` bounds for a single value)."""

    mean: float
    low: float | None
    high: float | None
    n: int

    @property
    def half_width(self) -> float | None:
        return None if self.high is None else self.high - self.mean


def mean_interval(
    values: Sequence[float | None], confidence: float = CONFIDENCE
) -> Interval | None:
    """Mean and Student-t interval of the finite ``values``; ``None`` if there are none."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return None
    mean = float(v.mean())
    if v.size == 1:
        return Interval(mean, None, None, 1)
    from scipy.stats import t

    half = float(t.ppf((1 + confidence) / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return Interval(mean, mean - half, mean + half, int(v.size))


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else math.nan


def images_to_target(records: Sequence[dict[str, Any]], target: float) -> int | None:
    """Labelled images when the mIoU first reaches ``target``; ``None`` if it never does."""
    for r in records:
        if _number(r.get("miou")) >= target:
            return int(r["labelled_images"])
    return None


def mean_over_range(x: Sequence[float], y: Sequence[float], low: float, high: float) -> float:
    """Mean of the piecewise-linear curve through ``(x, y)`` over ``[low, high]``.

    The trapezoid rule on the curve clipped to the range, divided by its width.
    ``x`` must be non-decreasing and cover the range.
    """
    if not high > low:
        raise ValueError(f"empty range [{low}, {high}]")
    area = 0.0
    for x0, y0, x1, y1 in zip(x[:-1], y[:-1], x[1:], y[1:], strict=True):
        a, b = max(x0, low), min(x1, high)
        if b <= a:
            continue
        slope = (y1 - y0) / (x1 - x0)
        area += (b - a) * ((y0 + slope * (a - x0)) + (y0 + slope * (b - x0))) / 2
    return area / (high - low)


def common_range(runs: Sequence[RunData]) -> tuple[float, float] | None:
    """The labelled-image range that every run's curve covers, or ``None``."""
    firsts = [r.records[0]["labelled_images"] for r in runs if r.records]
    lasts = [r.records[-1]["labelled_images"] for r in runs if r.records]
    if not firsts:
        return None
    low, high = float(max(firsts)), float(min(lasts))
    return (low, high) if high > low else None


def high_novelty_catch(run: RunData) -> tuple[int, int] | None:
    """``(caught, high)`` summed over missions 2..K (see the module docstring); ``None``
    when the run stored no novelty maps or had no mission after a model existed."""
    caught = high = 0
    used = False
    for prev, record in zip(run.records[:-1], run.records[1:], strict=True):
        novelty = run.cell_novelty(prev["mission"])
        beta = prev.get("beta")
        if novelty is None or not isinstance(beta, int | float):
            return None
        is_high = novelty > beta
        collected = run.collected(record["mission"])
        high += int(is_high.sum())
        caught += sum(1 for r, c in collected if is_high[r, c])
        used = True
    return (caught, high) if used else None


def _rate(counts: tuple[int, int] | None) -> float | None:
    if counts is None or counts[1] == 0:
        return None
    return counts[0] / counts[1]


def class_balance(records: Sequence[dict[str, Any]]) -> tuple[dict[str, float], float] | None:
    """Pixel share per class and normalised entropy of the final labelled pool."""
    if not records or not records[-1].get("pool_class_pixels"):
        return None
    pixels = {k: float(v) for k, v in records[-1]["pool_class_pixels"].items()}
    total = sum(pixels.values())
    if total <= 0:
        return None
    shares = {k: v / total for k, v in pixels.items()}
    p = np.array([s for s in shares.values() if s > 0])
    entropy = float(-(p * np.log(p)).sum() / math.log(len(shares))) if len(shares) > 1 else math.nan
    return shares, entropy


def _config_without_planner(run: RunData) -> str:
    config = {k: v for k, v in run.config.items() if k not in ("planner", "output")}
    return canonical(config)


# -- the summary ------------------------------------------------------------------------------


@dataclass
class MethodSummary:
    label: str
    assignment: dict[str, Any]
    n_runs: int
    incomplete: list[str]
    miou: list[Interval | None]
    labelled: list[Interval | None]
    images_to_target: Interval | None
    reached: int
    vs_best_lawnmower: float | None
    auc: Interval | None
    catch_rate: Interval | None
    catch_vs_oracle: Interval | None
    class_share: dict[str, Interval | None]
    class_entropy: Interval | None
    is_lawnmower: bool
    is_oracle: bool


@dataclass
class Summary:
    directory: Path
    target: float
    methods: list[MethodSummary]
    missions: int
    auc_range: tuple[float, float] | None
    class_names: list[str]
    replicate_keys: list[str]
    description: str = ""
    notes: list[str] = field(default_factory=list)


def summarize(matrix_dir: str | Path, target: float = 0.5) -> Summary:
    """Compute every statistic of the module docstring for a matrix directory."""
    if not 0.0 <= target <= 1.0:
        raise UserError(f"--target: expected an mIoU between 0 and 1, got {target}")
    meta, runs = load_runs(matrix_dir)
    methods = group_methods(runs)
    complete = [r for m in methods for r in m.runs]
    if not complete:
        raise UserError(f"{matrix_dir}: no complete run to summarize yet")
    missions = max(len(r.records) for r in complete)
    span = common_range(complete)
    class_names = list(
        dict.fromkeys(k for r in complete for k in (r.records[-1].get("pool_class_pixels") or {}))
    )
    oracle_rates = {
        _config_without_planner(r): _rate(high_novelty_catch(r))
        for r in complete
        if r.planner == ORACLE
    }
    summaries = [
        _summarize_method(m, target, missions, span, class_names, oracle_rates) for m in methods
    ]
    _compare_to_lawnmowers(summaries)
    notes = []
    if not oracle_rates:
        notes.append("no oracle run in the matrix: catches are not compared with the oracle")
    if span is None:
        notes.append("the runs share no range of labelled images: no AUC")
    replicate = sorted({k for r in runs for k in r.assignment if is_replicate_key(k)})
    return Summary(
        Path(matrix_dir),
        target,
        summaries,
        missions,
        span,
        class_names,
        replicate,
        meta.get("description") or "",
        notes,
    )


def _summarize_method(
    method: Method,
    target: float,
    missions: int,
    span: tuple[float, float] | None,
    class_names: list[str],
    oracle_rates: dict[str, float | None],
) -> MethodSummary:
    runs = method.runs
    per_mission = [[r.records[k] for r in runs if len(r.records) > k] for k in range(missions)]
    miou = [mean_interval([_number(rec.get("miou")) for rec in recs]) for recs in per_mission]
    labelled = [mean_interval([rec["labelled_images"] for rec in recs]) for recs in per_mission]
    to_target = [images_to_target(r.records, target) for r in runs]
    reached = sum(v is not None for v in to_target)
    auc = None
    if span is not None:
        auc = mean_interval(
            [
                mean_over_range(
                    [rec["labelled_images"] for rec in r.records],
                    [_number(rec.get("miou")) for rec in r.records],
                    *span,
                )
                for r in runs
            ]
        )
    rates, relative = [], []
    for run in runs:
        rate = _rate(high_novelty_catch(run))
        rates.append(rate)
        oracle = oracle_rates.get(_config_without_planner(run))
        if rate is not None and oracle:
            relative.append(rate / oracle)
    balances = [class_balance(r.records) for r in runs]
    balances = [b for b in balances if b is not None]
    planners = {r.planner for r in runs}
    return MethodSummary(
        label=method.label,
        assignment=method.assignment,
        n_runs=len(runs),
        incomplete=method.incomplete,
        miou=miou,
        labelled=labelled,
        images_to_target=mean_interval(to_target) if runs and reached == len(runs) else None,
        reached=reached,
        vs_best_lawnmower=None,
        auc=auc,
        catch_rate=mean_interval(rates),
        catch_vs_oracle=mean_interval(relative),
        class_share={c: mean_interval([b[0].get(c, 0.0) for b in balances]) for c in class_names},
        class_entropy=mean_interval([b[1] for b in balances]),
        is_lawnmower=bool(planners) and all("lawnmower" in p for p in planners),
        is_oracle=planners == {ORACLE},
    )


def _compare_to_lawnmowers(methods: list[MethodSummary]) -> None:
    reached = [m for m in methods if m.is_lawnmower and m.images_to_target is not None]
    if not reached:
        return
    best = min(m.images_to_target.mean for m in reached)
    for m in methods:
        if m.images_to_target is not None and best > 0:
            m.vs_best_lawnmower = m.images_to_target.mean / best


# -- output --------------------------------------------------------------------------------------


def _interval_columns(prefix: str, value: Interval | None) -> dict[str, Any]:
    if value is None:
        return {f"{prefix}_mean": "", f"{prefix}_ci_low": "", f"{prefix}_ci_high": ""}
    return {
        f"{prefix}_mean": value.mean,
        f"{prefix}_ci_low": "" if value.low is None else value.low,
        f"{prefix}_ci_high": "" if value.high is None else value.high,
    }


def summary_rows(summary: Summary) -> list[dict[str, Any]]:
    """One flat row per method, as ``summary.csv`` holds them (empty where undefined)."""
    keys = sorted({k for m in summary.methods for k in m.assignment})
    rows = []
    for m in summary.methods:
        row: dict[str, Any] = {"method": m.label}
        row.update({k: _text(m.assignment[k]) if k in m.assignment else "" for k in keys})
        row["n_runs"] = m.n_runs
        row["n_incomplete"] = len(m.incomplete)
        for k in range(summary.missions):
            row.update(_interval_columns(f"miou_m{k + 1}", m.miou[k]))
            row[f"labelled_m{k + 1}_mean"] = "" if m.labelled[k] is None else m.labelled[k].mean
        row.update(_interval_columns("images_to_target", m.images_to_target))
        row["target_reached_runs"] = m.reached
        row["images_vs_best_lawnmower"] = "" if m.vs_best_lawnmower is None else m.vs_best_lawnmower
        row.update(_interval_columns("auc", m.auc))
        row.update(_interval_columns("high_novelty_caught", m.catch_rate))
        row.update(_interval_columns("caught_vs_oracle", m.catch_vs_oracle))
        row.update(_interval_columns("class_entropy", m.class_entropy))
        for c in summary.class_names:
            share = m.class_share.get(c)
            row[f"share_{c}"] = "" if share is None else share.mean
        rows.append(row)
    return rows


def summary_csv(summary: Summary) -> str:
    rows = summary_rows(summary)
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return out.getvalue()


def fmt(value: Interval | None, digits: int = 3, percent: bool = False) -> str:
    """``mean ± half-width`` (or just the mean for one run; ``–`` for nothing)."""
    if value is None:
        return "–"
    scale, unit = (100.0, " %") if percent else (1.0, "")
    text = f"{value.mean * scale:.{digits}f}"
    if value.half_width is not None:
        text += f" ± {value.half_width * scale:.{digits}f}"
    return text + unit


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines + [""]


def markdown_tables(summary: Summary) -> list[str]:
    """The summary's tables as Markdown lines (``summary.md`` and the report share them)."""
    ms = summary.methods
    lines = [
        "### mIoU after each mission",
        "",
        f"Mean ± half-width of the {CONFIDENCE:.0%} confidence interval over runs (Student t); "
        "n = complete runs. Labelled images (mean) in brackets.",
        "",
    ]
    header = ["method", "n"] + [f"mission {k + 1}" for k in range(summary.missions)]
    rows = []
    for m in ms:
        cells = []
        for k in range(summary.missions):
            lab = m.labelled[k]
            cells.append(fmt(m.miou[k]) + (f" ({lab.mean:.0f})" if lab is not None else ""))
        rows.append([m.label, str(m.n_runs)] + cells)
    lines += _table(header, rows)

    span = summary.auc_range
    auc_head = f"AUC ({span[0]:.0f}–{span[1]:.0f} images)" if span else "AUC"
    lines += ["### Data efficiency", ""]
    rows = []
    for m in ms:
        if m.images_to_target is not None:
            to_target = fmt(m.images_to_target, digits=1)
        else:
            to_target = f"not reached ({m.reached}/{m.n_runs} runs)" if m.n_runs else "–"
        vs = "–" if m.vs_best_lawnmower is None else f"{m.vs_best_lawnmower:.2f}×"
        rows.append([m.label, to_target, vs, fmt(m.auc)])
    lines += _table(
        ["method", f"images to mIoU ≥ {summary.target:g}", "vs best lawnmower", auc_head], rows
    )

    lines += ["### High-novelty cells caught", ""]
    rows = []
    for m in ms:
        vs = (
            "1 (oracle)"
            if m.is_oracle and m.catch_vs_oracle is not None
            else fmt(m.catch_vs_oracle, 2)
        )
        rows.append([m.label, fmt(m.catch_rate, 1, percent=True), vs])
    lines += _table(["method", "caught", "vs oracle"], rows)

    lines += ["### Class balance of the labelled pool after the last mission", ""]
    rows = [
        [m.label, fmt(m.class_entropy, 2)]
        + [fmt(m.class_share.get(c), 1, percent=True) for c in summary.class_names]
        for m in ms
    ]
    lines += _table(["method", "entropy"] + summary.class_names, rows)
    return lines


def summary_markdown(summary: Summary) -> str:
    lines = [f"# Summary of {summary.directory}", ""]
    if summary.description:
        lines += [summary.description, ""]
    n_complete = sum(m.n_runs for m in summary.methods)
    incomplete = [name for m in summary.methods for name in m.incomplete]
    pooled = ", ".join(summary.replicate_keys) or "nothing (one run per method)"
    lines += [
        f"{n_complete} complete runs in {len(summary.methods)} methods; replicates pooled over "
        f"{pooled}. Target mIoU {summary.target:g}.",
        "",
    ]
    if incomplete:
        lines += [f"Left out, not complete ({len(incomplete)}): " + ", ".join(incomplete), ""]
    lines += [f"Note: {n}." for n in summary.notes] + ([""] if summary.notes else [])
    lines += markdown_tables(summary)
    lines += ["### Definitions", "", *_definitions(), ""]
    return "\n".join(lines)


def _definitions() -> list[str]:
    doc = (__doc__ or "").split("one run has no interval):", 1)[-1]
    return [
        line.removeprefix("  ") if not line.startswith("*") else line
        for line in doc.strip().splitlines()
    ]


def write_summary(summary: Summary) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.md`` into the matrix directory (atomically)."""
    csv_path = summary.directory / "summary.csv"
    md_path = summary.directory / "summary.md"
    write_text(csv_path, summary_csv(summary))
    write_text(md_path, summary_markdown(summary))
    return csv_path, md_path
