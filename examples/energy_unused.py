"""Moves of the battery a matrix's runs left unused, per method (issue 24).

Per run: the sum over missions of ``missions.energy - path_length -
overview_energy`` (the low flight's moves and the pass at altitude's); per
method (the runs' assignment without the seed): mean and range over runs.

    .venv/bin/python examples/energy_unused.py runs/global
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import yaml


def main() -> None:
    root = Path(sys.argv[1])
    by_method: dict[str, list[int]] = defaultdict(list)
    for run in sorted(p for p in root.iterdir() if (p / "COMPLETE").exists()):
        config = yaml.safe_load((run / "config.yaml").read_text())
        energy = config["missions"]["energy"]
        records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        unused = sum(energy - r["path_length"] - (r.get("overview_energy") or 0) for r in records)
        method = "__".join(
            p for p in run.name.rsplit("__", 1)[0].split("__") if not p.startswith("seed=")
        )
        by_method[method].append(unused)
    print("| method | runs | moves unused over the missions (mean, range) |")
    print("|---|---|---|")
    for method, values in by_method.items():
        mean = sum(values) / len(values)
        print(f"| {method} | {len(values)} | {mean:.1f} ({min(values)}-{max(values)}) |")


if __name__ == "__main__":
    main()
