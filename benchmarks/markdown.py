"""Markdown tables of a ``run.py --out`` JSON file: ``python benchmarks/markdown.py results.json``.

``BENCHMARKS.md`` pastes these tables under its text; regenerating them from
the JSON keeps the two in step. Each benchmark has one table function; a
benchmark missing from the file is left out, an errored case shows its error.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator


def _ms(f: dict | None) -> str:
    return "-" if not f else f"{1e3 * f['median_s']:.2f}"


def _x(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _ran(
    rows: list[dict],
    out: list[list[str]],
    width: int,
    lead: Callable[[dict], list[str]] | None = None,
) -> Iterator[dict]:
    """The cases of ``rows`` that ran; each errored one goes to ``out`` as one row: the cells
    of ``lead(case)``, then its error, padded to ``width`` cells."""
    for r in rows:
        if "error" in r:
            cells = [*(lead(r) if lead else []), "error: " + r["error"]]
            out.append(cells + [""] * (width - len(cells)))
        else:
            yield r


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def knn(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 12, lambda r: [str(r["case"]["dim"]), f"{r['case']['pool']:,}"]):
        c = r["case"]
        approx = []
        for key in ("ivf_nprobe8", "ivf_nprobe32", "hnsw"):
            f = r.get(key)
            approx.append(
                "-"
                if not f
                else f"{_ms(f)} / {f['recall_at_20']:.3f} / x{_x(f['speedup_vs_torch'], 1)} / {f['build_s']:.1f}"
            )
        out.append(
            [
                str(c["dim"]),
                f"{c['pool']:,}",
                _ms(r["bound"]),
                f"{_ms(r['torch'])} (x{_x(r['torch_vs_bound'])})",
                f"{_ms(r['faiss_flat'])} (x{_x(r['faiss_flat_vs_bound'])})",
                *approx,
                f"{r['peak_rss_mb']:.0f}",
            ]
        )
    header = [
        "D",
        "pool",
        "bound mm+topk ms",
        "torch exact ms (x bound)",
        "faiss flat ms (x bound)",
    ]
    header += [
        "IVF nprobe 8: ms / recall@20 / speed-up / build s",
        "IVF nprobe 32: ms / recall / speed-up / build s",
        "HNSW: ms / recall / speed-up / build s",
        "peak RSS MiB",
    ]
    return table(header, out)


def scoring(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 4):
        layer = r.get("layer", "conv5_1")  # runs before the layer was recorded used conv5_1
        full = r.get("flow_added_vs_full_forward")
        out += [
            [f"forward pass to {layer} (embed, pooled)", _ms(r["forward_embed"]), "1 (baseline)", ""],
            ["forward pass, whole net (predict_proba)", _ms(r["forward_proba"]), "", ""],
            ["flow: whitening + MAF on 64 vectors", _ms(r["flow_vectors"]),
             _x(r["flow_added_vs_forward"], 3),
             f"x{full:.3f} of predict_proba; target < 0.10" if full else "target < 0.10"],
            ["flow: score (embed + flow)", _ms(r["flow_score"]), _x(r["flow_score_vs_forward"]), ""],
            ["knn (torch exact, 12,800-vector pool) on 64 vectors", _ms(r["knn_vectors"]),
             _x(r["knn_added_vs_forward"], 3), ""],
            ["knn: score", _ms(r["knn_score"]), "", ""],
            ["softmax: score", _ms(r["softmax_score"]), _x(r["softmax_score_vs_forward"]),
             "vs predict_proba"],
            ["random: score", _ms(r["random_score"]), _x(r["random_score_vs_forward"], 4), ""],
        ]  # fmt: skip
        for samples in (50, 10):
            key = f"mc_dropout{samples}"
            if f"{key}_score" in r:
                out.append([f"mc_dropout ({samples} passes): score", _ms(r[f"{key}_score"]), "",
                            f"x{r[f'{key}_vs_knn_score']:.1f} of knn's score"])  # fmt: skip
    return table(["what (one 128 px cell)", "median ms", "x forward pass", "note"], out)


def planner(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 2, lambda r: [r["case"]["planner"]]):
        for side, g in r["grids"].items():
            boxed = g["boxed_in_step_s"]
            out.append(
                [
                    r["case"]["planner"],
                    f"{side} x {side}",
                    f"{1e6 * g['step_median_s']:.0f}",
                    f"{_x(g['step_vs_smallest_grid'], 1)}",
                    f"{1e6 * g['step_mean_s']:.0f}",
                    f"{1e3 * g['step_max_s']:.2f}",
                    "-" if boxed is None else f"{1e3 * boxed:.2f}",
                    f"{1e3 * g['reset_median_s']:.1f}",
                ]
            )
    header = ["planner", "grid", "step median us", "x 10 x 10", "step mean us", "step max ms"]
    return table(header + ["boxed-in step ms", "reset ms"], out)


def segmenter(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 2):
        c = r["case"]
        out += [
            [f"fit on {c['pool']} cells ({r['epochs']} epochs, best {r['best_epoch']})",
             f"{r['fit_s']:.1f} s wall, {r['fit_cpu_s']:.1f} s CPU"],
            [f"whole-map evaluation, {r['whole_map_cells']} cells",
             f"{r['whole_map']['median_s']:.2f} s wall, {r['whole_map_cpu_s']:.1f} s CPU"],
            [f"one forward pass of {r['batch_cells']} cells (baseline)",
             f"{_ms(r['forward_batch'])} ms; whole map = x{_x(r['map_vs_batch'], 1)}"],
            ["whole-map mIoU / pixel accuracy", f"{r['miou']:.3f} / {r['pixel_accuracy']:.3f}"],
            ["peak RSS", f"{r['peak_rss_mb']:.0f} MiB"],
        ]  # fmt: skip
    return table(["default fcn, 24 x 24-cell textured map", "figure"], out)


def _variant(r: dict) -> str:
    """The segmenter variant of a mission case (runs before variants: ``default``)."""
    return r.get("variant", r.get("case", {}).get("variant", "default"))


def mission(rows: list[dict]) -> str:
    if len({_variant(r) for r in rows}) > 1:
        return mission_variants(rows)
    out = []
    for r in _ran(rows, out, 9):
        for m in r["missions"]:
            out.append(
                [
                    str(m["mission"]),
                    m["planner"],
                    str(m["labelled_images"]),
                    *(f"{m[f'{p}_s']:.1f}" for p in ("fly", "train", "refit", "evaluate")),
                    f"{m['cycle_s']:.1f} (x{_x(m['cycle_vs_train'])})",
                    f"{m['miou']:.3f}",
                ]
            )
        out.append([f"setup {r['setup_s']:.1f} s, peak RSS {r['peak_rss_mb']:.0f} MiB"] + [""] * 8)
    header = ["mission", "planner", "labelled", "fly s", "train s", "refit s", "evaluate s"]
    return table(header + ["cycle s (x last train)", "mIoU"], out)


def mission_variants(rows: list[dict]) -> str:
    """The segmenter variants of ``--mission-segmenters``, each against ``default``'s cycle
    of the same mission and grid in the same invocation."""
    out = []

    def lead(r: dict) -> list[str]:
        grid = r.get("grid") or r.get("case", {}).get("grid", "24x24")
        return [grid.replace("x", " x "), _variant(r)]

    for r in _ran(rows, out, 11, lead):
        for m in r["missions"]:
            pretrain = m.get("pretrain_s")
            out.append(
                [
                    *lead(r),
                    str(m["mission"]),
                    str(m["labelled_images"]),
                    *(f"{m[f'{p}_s']:.1f}" for p in ("train", "refit", "evaluate")),
                    f"{m['cycle_s']:.1f}",
                    _x(m.get("cycle_vs_default")),
                    "-" if pretrain is None else f"{pretrain:.1f}",
                    _x(m.get("pretrain_vs_default_cycle")),
                ]
            )
    header = ["world", "variant", "mission", "labelled", "train s", "refit s", "evaluate s"]
    header += ["cycle s", "cycle / default", "pretrain s", "pretrain / default's mission-1 cycle"]
    return table(header, out)


def realtime(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 9):
        for name, f in r["backends"].items():
            out.append(
                [
                    f"{name} ({r['pool']:,} x {r['dim']})",
                    f"{f['build_s']:.1f}",
                    f"{1e3 * f['score_s']:.1f}",
                    f"{1e3 * f['search_only']['median_s']:.1f}",
                    f"{1e3 * f['heatmap_s']:.2f}",
                    f"{1e3 * f['planner_s']:.2f}",
                    f"{1e3 * f['step_s']:.1f} (max {1e3 * f['step_max_s']:.0f})",
                    f"{_x(f['step_vs_exact'])}",
                    "yes" if f["within_budget"] else "**no**",
                ]
            )
        out.append([f"peak RSS {r['peak_rss_mb']:.0f} MiB"] + [""] * 8)
    header = ["index", "build s", "embed+search ms", "search only ms", "heatmap ms"]
    return table(header + ["ipp ms", "step ms", "x exact", "< 100 ms"], out)


def scale(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 2, lambda r: [f"{r['case']['bands']} bands"]):
        c = r["case"]
        out += [
            [f"{c['bands']} bands: map", f"{r['map_shape']} float32, {r['map_mb']:.0f} MiB per epoch"],
            ["generation (both epochs)", f"{r['generate_s']:.0f} s, peak RSS {r['generate_peak_rss_mb']:.0f} MiB"],
        ]  # fmt: skip
        for m in r["missions"]:
            phases = ", ".join(
                f"{p} {m[f'{p}_s']:.0f} s" for p in ("fly", "train", "refit", "evaluate")
            )
            out.append([f"mission {m['mission']} ({m['planner']}, {m['labelled_images']} cells)",
                        f"{phases}; peak RSS {m['peak_rss_mb']:.0f} MiB; mIoU {m['miou']:.3f}"])  # fmt: skip
        ok = "within" if r["within_bound"] else "**over**"
        out.append(
            ["mission process peak RSS", f"{r['mission_process_peak_rss_mb']:.0f} MiB ({ok} 4 GiB)"]
        )
    return table(["RIT-18-sized synthetic world", "figure"], out)


def serve(rows: list[dict]) -> str:
    out = []
    for r in _ran(rows, out, 2):
        ms = {k: f"{1e3 * v:.2f}" for k, v in r["server_median_s"].items()}
        ok = "yes" if r["within_budget"] else "**no**"
        grid = f"{r['grid'][0]} x {r['grid'][1]} cells of {r['cell_size']} px"
        rss = r["server_peak_rss_mb"]
        out += [
            [f"scored steps (ipp + knn, {grid}, pool {r['pool_cells']} cells)", str(r["steps"])],
            ["round trip p50 / p95 / max ms", f"{1e3 * r['p50_s']:.1f} / {1e3 * r['p95_s']:.1f} / {1e3 * r['max_s']:.1f}"],
            ["in-process scoring of one cell, median ms (baseline)", f"{1e3 * r['score_in_process_s']:.2f}"],
            ["round trip p50 / p95, x scoring", f"x{_x(r['p50_vs_score'], 1)} / x{_x(r['p95_vs_score'], 1)}"],
            ["server, median ms: decode / score / plan / commit",
             f"{ms['decode']} / {ms['score']} / {ms['plan']} / {ms['commit']}"],
            [f"unscored steps (mission 1, no model): {r['unscored_steps']}, p50 / p95 ms",
             f"{1e3 * r['unscored_p50_s']:.1f} / {1e3 * r['unscored_p95_s']:.1f}"],
            ["p95 < 100 ms", ok],
            ["p95 <= 25 ms (issue 28)", "-" if "within_target" not in r else "yes" if r["within_target"] else "**no**"],
            ["server start / retrain (train + refit) s",
             f"{r['startup_s']:.1f} / {r['retrain_s']:.1f} ({r['retrain_train_s']:.1f} + {r['retrain_refit_s']:.1f})"],
            ["server peak RSS", "-" if rss is None else f"{rss:.0f} MiB"],
        ]  # fmt: skip
    return table(["planner service, one step over HTTP", "figure"], out)


TABLES: dict[str, Callable[[list[dict]], str]] = {
    "knn": knn,
    "scoring": scoring,
    "planner": planner,
    "segmenter": segmenter,
    "mission": mission,
    "realtime": realtime,
    "serve": serve,
    "scale": scale,
}


def render(report: dict) -> str:
    """Every benchmark of ``report`` as a ``### name`` section with its table."""
    parts = []
    for name, rows in report["benchmarks"].items():
        if name in TABLES:
            parts.append(f"### {name}\n\n{TABLES[name](rows)}\n")
    return "\n".join(parts)


if __name__ == "__main__":
    for path in sys.argv[1:]:
        with open(path) as f:
            print(render(json.load(f)))
