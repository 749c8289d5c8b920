# The core of dubai-memory.yaml, sized for one session on 2 cores: the
# memory comparison on real imagery (Dubai tile 1 the survey, tile 3 the
# calibration map; see examples/dubai/tile.yaml). From spread starts: the big
# lawnmower, the small lawnmower with memory on and off, ipp with kNN (memory
# on and off), flow and the random field, and the oracle on kNN and flow
# (the ceiling for the catch ratio). From fixed starts, where memory matters
# most: ipp + kNN with memory on and off. 11 arms x 3 seeds = 33 runs; the
# full matrix (51 runs) adds flow and random from fixed starts, the oracle
# from fixed starts and the small lawnmower from fixed starts.
#
#   novelmap matrix examples/matrices/dubai-memory-core.yaml --dry-run
#   novelmap matrix examples/matrices/dubai-memory-core.yaml --workers 2 --resume
#   novelmap summarize runs/dubai-memory-core
description: >-
  Mission memory on a real scene (Dubai tile 1, tile 3 as calibration), core
  arms: lawnmowers, ipp with kNN (memory on and off), flow and random, the
  oracle on kNN and flow from spread starts; ipp + kNN with memory on and off
  from fixed starts; 5 missions, 3 seeds.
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
  - {planner.name: oracle, novelty.name: random}
  - {planner.name: [big_lawnmower, small_lawnmower, oracle],
     planner.params: {memory_annotated: false, memory_prior: false}}
  - {planner.name: ipp, planner.params: {memory_annotated: false, memory_prior: false},
     novelty.name: [flow, random]}
  - {planner.name: [big_lawnmower, ipp, oracle], planner.params: {avoid_annotated: false}}
  # Fixed starts only for ipp + kNN.
  - {missions.start: fixed, planner.name: [big_lawnmower, small_lawnmower, oracle]}
  - {missions.start: fixed, novelty.name: [flow, random]}
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
output: runs/dubai-memory-core
