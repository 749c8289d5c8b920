"""``tour``: time per ``step`` of the tour planner on the default grid (24 x 24, 60 moves).

Missions start at the four spread starts (the quadrant centres) over seeded
random smooth novelty fields (``novelmap.testing.flights.blob_field`` with
noise), once with a memory that holds an overview's coarse map of the whole
grid (the field's cell means blurred, in its own quartiles) and once with an
empty memory, as in mission 2 without an overview. Every ``step`` call is
timed on its own; the planner service's budget is 100 ms at p95 per step.
Solves (the steps that call PyVRP) are reported apart.

    .venv/bin/python benchmarks/bench_tour.py [--missions-per-start 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from novelmap.interfaces import MissionMemory
from novelmap.mission.flight import Flight
from novelmap.testing.flights import blob_field, cell_means, make_observe, make_spec
from novelmap_planners.tour import TourPlanner

GRID, ENERGY = (24, 24), 60
STARTS = [(6, 6), (6, 18), (18, 18), (18, 6)]


def overview_of(means: np.ndarray) -> np.ndarray:
    """The cell means averaged over 4 x 4 blocks, in the blocks' own quartiles."""
    rows, cols = means.shape
    blocks = means.reshape(rows // 4, 4, cols // 4, 4).mean(axis=(1, 3))
    coarse = np.repeat(np.repeat(blocks, 4, axis=0), 4, axis=1)
    alpha, beta = np.quantile(coarse, [0.25, 0.75])
    return (coarse - alpha) / (beta - alpha)


def fly_timed(planner: TourPlanner, spec, observe) -> list[float]:
    """One mission under the host's rules; the seconds of every ``step`` call."""
    flight = Flight(planner)
    flight.start(spec)
    times = []
    while not flight.over:
        observation = observe(flight.here, flight.energy)
        t0 = time.perf_counter()
        flight.advance(observation)
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions-per-start", type=int, default=5)
    args = parser.parse_args()
    out = {}
    for memory_kind in ("overview", "empty"):
        steps, solves, n_solves = [], [], 0
        for seed in range(args.missions_per_start):
            rng = np.random.default_rng(seed)
            centre = (float(rng.uniform(0, 23)), float(rng.uniform(0, 23)))
            field = blob_field(GRID, centre, sigma=4.0, noise=0.2, seed=seed)
            memory = MissionMemory.empty(GRID)
            if memory_kind == "overview":
                memory = memory.copy(overview=overview_of(cell_means(field, GRID)))
            for start in STARTS:
                spec = make_spec(GRID, start, ENERGY, field, seed)
                spec = dataclasses.replace(spec, memory=memory.copy(readonly=True))
                planner = TourPlanner()
                steps += fly_timed(planner, spec, make_observe(field))
                solves += planner.solve_seconds_
                n_solves += len(planner.solve_seconds_)
        ms = np.array(steps) * 1000
        sv = np.array(solves) * 1000
        out[memory_kind] = {
            "steps": len(ms),
            "step_p50_ms": round(float(np.percentile(ms, 50)), 2),
            "step_p95_ms": round(float(np.percentile(ms, 95)), 2),
            "step_max_ms": round(float(ms.max()), 2),
            "solves": n_solves,
            "solve_p50_ms": round(float(np.percentile(sv, 50)), 2),
            "solve_p95_ms": round(float(np.percentile(sv, 95)), 2),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
