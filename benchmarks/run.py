"""novelmap's benchmark suite: ``python benchmarks/run.py [--quick] [--only knn,planner]``.

Each benchmark module (``bench_<name>.py`` next to this file) defines
``cases(options) -> list[dict]`` and ``run(case, options) -> dict``. Every
case runs in a **fresh subprocess**, so that the peak resident set size it
reports (``VmHWM``, see ``common.peak_rss_mb``) belongs to that case alone
and no case inherits another's caches, allocator state or thread pools. The child writes its
figures as JSON; this parent collects them, adds the machine, the command and
the load average at start and end, prints one line per case and writes the
whole set to ``--out``.

Figures are read by people (``BENCHMARKS.md``), never asserted on.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # run as a script or imported by the smoke test
    sys.path.insert(0, str(HERE))

#: Benchmarks in the order they run; ``scale`` is left out of ``--quick``.
BENCHMARKS = ("knn", "scoring", "planner", "segmenter", "mission", "realtime", "serve", "scale")
QUICK_EXCLUDED = ("scale",)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from bench_mission import VARIANTS  # light: it imports novelmap only to run a case

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default="", help="comma-separated benchmark names (default: all)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for the smoke test")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per figure (median)")
    p.add_argument("--out", default="", help="write every figure as JSON to this file")
    p.add_argument("--threads", type=int, default=2, help="torch and faiss threads")
    p.add_argument("--scale-missions", type=int, default=1, help="missions of the scale run")
    p.add_argument(
        "--scale-bands", default="6", help="comma-separated band counts of the scale run (4, 6)"
    )
    p.add_argument(
        "--mission-grids",
        default="24x24",
        help="comma-separated COLSxROWS synthetic worlds of the mission benchmark (e.g. 24x24,50x34)",
    )
    p.add_argument(
        "--mission-segmenters",
        default="default",
        type=mission_segmenters,
        help="comma-separated segmenter variants of the mission benchmark, each timed against "
        f"'default' in the same invocation (known: {', '.join(VARIANTS)})",
    )
    p.add_argument(
        "--knn-max-pool", type=int, default=1_000_000, help="largest kNN pool benchmarked"
    )
    p.add_argument(
        "--hnsw-max-pool",
        type=int,
        default=100_000,
        help="largest pool an HNSW graph is built for (the build is single-threaded)",
    )
    p.add_argument(
        "--omp-wait-policy",
        default="PASSIVE",
        help="OMP_WAIT_POLICY of the benchmark processes unless already set; 'default' leaves it",
    )
    p.add_argument("--timeout", type=int, default=900, help="seconds per case before it is killed")
    # Internal: run one case in this process and write its figures to a file.
    p.add_argument("--case", default="", help=argparse.SUPPRESS)
    p.add_argument("--result", default="", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def mission_segmenters(text: str) -> str:
    """``--mission-segmenters`` checked against ``bench_mission.VARIANTS`` (an unknown
    name is argparse's one-line error listing the known ones), kept as given."""
    from bench_mission import variant_names

    variant_names(text)
    return text


def selected(options: argparse.Namespace) -> list[str]:
    names = [n.strip() for n in options.only.split(",") if n.strip()] or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise SystemExit(f"unknown benchmark(s) {unknown}; known: {', '.join(BENCHMARKS)}")
    if options.quick and not options.only:
        names = [n for n in names if n not in QUICK_EXCLUDED]
    return names


def module(name: str):
    return importlib.import_module(f"bench_{name}")


def set_threads(n: int) -> None:
    """Thread counts of torch and faiss, where the benchmark imported them.

    Benchmarks that need neither (``planner``) do not pay for importing them.
    """
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    if "faiss" in sys.modules:
        sys.modules["faiss"].omp_set_num_threads(n)


def run_child(options: argparse.Namespace) -> None:
    """Run one case here (we are the fresh subprocess) and write its figures."""
    from common import current_rss_mb, peak_rss_mb

    name, case = json.loads(options.case)
    bench = module(name)
    set_threads(options.threads)
    baseline_rss = current_rss_mb()  # interpreter + imports, before the case allocates
    t0 = time.perf_counter()
    figures = bench.run(case, options)
    figures.update(
        case=case,
        omp_wait_policy=os.environ.get("OMP_WAIT_POLICY", ""),
        torch_threads=options.threads,
        wall_s=time.perf_counter() - t0,
        rss_after_imports_mb=baseline_rss,
        peak_rss_mb=peak_rss_mb(),
    )
    Path(options.result).write_text(json.dumps(figures))


def child_command(name: str, case: dict, options: argparse.Namespace, result: str) -> list[str]:
    cmd = [sys.executable, str(HERE / "run.py"), "--case", json.dumps([name, case])]
    cmd += [
        "--result",
        result,
        "--repeats",
        str(options.repeats),
        "--threads",
        str(options.threads),
    ]
    cmd += ["--scale-missions", str(options.scale_missions), "--scale-bands", options.scale_bands]
    cmd += ["--knn-max-pool", str(options.knn_max_pool)]
    cmd += ["--hnsw-max-pool", str(options.hnsw_max_pool)]
    return cmd + (["--quick"] if options.quick else [])


def child_environment(options: argparse.Namespace) -> dict[str, str]:
    """The environment of a case's subprocess.

    ``OMP_WAIT_POLICY`` defaults to ``PASSIVE`` unless it is set already: with
    OpenMP's default spin-waiting, a thread that waits at a barrier keeps its
    core busy, and on a machine with more runnable threads than cores it
    starves the very thread it waits for. Measured on the 2-core shared
    machine of BENCHMARKS.md: one FCN forward pass on one cell took 570 ms
    on 2 spinning threads, 9 ms on 2 passive ones, 9 ms on 1 thread.
    ``--omp-wait-policy default`` leaves the variable alone.
    """
    env = dict(os.environ)
    if options.omp_wait_policy != "default":
        env.setdefault("OMP_WAIT_POLICY", options.omp_wait_policy)
    return env


def run_case(name: str, case: dict, options: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="novelmap-bench-") as tmp:
        result = os.path.join(tmp, "result.json")
        proc = subprocess.run(
            child_command(name, case, options, result),
            capture_output=True,
            text=True,
            timeout=options.timeout,
            cwd=tmp,  # runs write nothing into the repository
            env=child_environment(options),
        )
        if proc.returncode != 0 or not os.path.exists(result):
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
            return {"case": case, "error": f"exit {proc.returncode}: " + " | ".join(tail)}
        return json.loads(Path(result).read_text())


def main(argv: list[str] | None = None) -> dict[str, Any]:
    options = parse_args(argv)
    if options.case:
        run_child(options)
        return {}
    from common import machine

    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    report: dict[str, Any] = {
        "command": " ".join(
            [Path(sys.executable).name, "benchmarks/run.py", *(argv or sys.argv[1:])]
        ),
        "date": started,
        "machine": machine(),
        "quick": options.quick,
        "repeats": options.repeats,
        "threads": options.threads,
        "benchmarks": {},
    }
    t0 = time.perf_counter()
    for name in selected(options):
        bench = module(name)
        rows = []
        for case in bench.cases(options):
            row = run_case(name, case, options)
            rows.append(row)
            print(f"[{name}] {bench.summary(row)}", flush=True)
        # Figures across cases (ratios to another case of the same invocation): here,
        # where every case's result is known; each case ran in its own subprocess.
        if hasattr(bench, "combine"):
            rows = bench.combine(rows)
            for line in getattr(bench, "combined_summary", lambda rows: [])(rows):
                print(f"[{name}] {line}", flush=True)
        report["benchmarks"][name] = rows
    report["total_wall_s"] = time.perf_counter() - t0
    report["loadavg_end"] = list(os.getloadavg())
    if options.out:
        Path(options.out).write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
