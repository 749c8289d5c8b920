"""Re-run finished run directories with today's code and compare what they stored.

    python examples/reproduce.py RUN_DIR [RUN_DIR ...] --out SCRATCH [--threads N]

Each run's ``config.yaml`` is run again with ``novelmap run`` into
``SCRATCH/<run name>`` (``--threads`` sets the thread count the original
computed with: ``run.json``'s ``torch_threads`` where it has one, else a
matrix worker's share of the cores, 1 on 2 workers of 2 cores). Then every
mission's record (all but its wall-clock ``seconds``), ``path.json`` and the
arrays of ``maps.npz`` must be identical. One line per run; exit 1 if any
differs. Identity holds only on the same CPU kernels: where ``run.json``
records another kernel set than this machine's (``platform.capability``,
e.g. AVX-512 against AVX2), or none, the line says so, since such a run can
differ by rounding without any change of code. docs/results.md says what it
gave.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from novelmap.threads import compute_platform


def differences(old: Path, new: Path) -> list[str]:
    """What differs between two run directories' missions (empty: identical)."""
    problems = []
    records = [
        [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in lines]
        for lines in (
            (d / "metrics.jsonl").read_text(encoding="utf-8").splitlines() for d in (old, new)
        )
    ]
    if records[0] != records[1]:
        problems.append("metrics.jsonl records")
    for mission in range(1, len(records[0]) + 1):
        folder = Path("missions") / f"{mission:03d}"
        if (old / folder / "path.json").read_bytes() != (new / folder / "path.json").read_bytes():
            problems.append(f"{folder}/path.json")
        if (old / folder / "maps.npz").exists():
            a, b = np.load(old / folder / "maps.npz"), np.load(new / folder / "maps.npz")
            if sorted(a.files) != sorted(b.files) or any(
                not np.array_equal(a[k], b[k]) for k in a.files
            ):
                problems.append(f"{folder}/maps.npz")
    return problems


def platform_note(info: dict, here: dict) -> str:
    """Why a run may differ without a change of code: it came from other CPU kernels."""
    recorded = info.get("platform_earlier") or info.get("platform")
    if recorded is None:
        return f" (run.json records no CPU; this machine computes with {here['capability']})"
    if recorded.get("capability") != here["capability"]:
        return (
            f" (computed with {recorded.get('capability')} on {recorded.get('model')}, re-run with "
            f"{here['capability']} on {here['model']}: other kernels round float32 sums "
            "differently, so numbers may differ without any change of code)"
        )
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    failed = 0
    here = compute_platform()
    for run in args.runs:
        info = json.loads((run / "run.json").read_text())
        threads = info.get("torch_threads", args.threads)
        out = args.out / run.name
        command = [sys.executable, "-m", "novelmap", "run", str(run / "config.yaml"), "--out"]
        command += [str(out), "-q"] + ([f"--set=threads={threads}"] if threads else [])
        if subprocess.run(command, env=env).returncode != 0:
            failed += 1
            print(f"{run.name}: the re-run failed (its error is above)")
            continue
        problems = differences(run, out)
        failed += bool(problems)
        verdict = "identical" if not problems else "differs: " + ", ".join(problems)
        print(f"{run.name}: {verdict}{platform_note(info, here)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
