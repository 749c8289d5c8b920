# memory.yaml's comparison on real imagery: the Dubai world of
# examples/dubai/tile.yaml (tile 1 the survey, tile 3 the calibration map;
# assemble them first, see that file). The paper's planners, ipp with kNN,
# flow and random novelty from spread and fixed starts, the oracle on the same
# configs (not on the random field), and memory off for ipp + kNN and the small
# lawnmower; 5 missions of 60 moves, 3 seeds, 1 torch thread per run.
# 17 arms x 3 seeds = 51 runs (arms as in memory.yaml).
#
#   novelmap matrix examples/matrices/dubai-memory.yaml --dry-run
#   novelmap matrix examples/matrices/dubai-memory.yaml --workers 2 --resume
#   novelmap summarize runs/dubai-memory
description: >-
  Mission memory on a real scene (Dubai tile 1, tile 3 as calibration): big
  and small lawnmower, ipp with kNN, flow and random novelty from spread and
  fixed starts, the oracle on the same configs; memory on, and off for
  ipp + kNN and the small lawnmower; 5 missions, 3 seeds.
base: ../dubai/tile.yaml
set:
  missions.count: 5
  threads: 1
axes:
  planner.name: [big_lawnmower, small_lawnmower, ipp, oracle]
  planner.params:
    - {}
    - {memory_annotated: false, memory_prior: false}
    - {avoid_annotated: false}
  novelty.name: [knn, flow, random]
  missions.start: [spread, fixed]
  seed: [0, 1, 2]
exclude:
  - {planner.name: [big_lawnmower, small_lawnmower], novelty.name: [flow, random]}
  - {planner.name: big_lawnmower, missions.start: fixed}
  - {planner.name: oracle, novelty.name: random}
  - {planner.name: [big_lawnmower, small_lawnmower, oracle],
     planner.params: {memory_annotated: false, memory_prior: false}}
  - {planner.name: ipp, planner.params: {memory_annotated: false, memory_prior: false},
     novelty.name: [flow, random]}
  - {planner.name: [big_lawnmower, ipp, oracle], planner.params: {avoid_annotated: false}}
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
output: runs/dubai-memory
