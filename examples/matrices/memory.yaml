# Mission memory (issue 13): do planners gain from what earlier missions
# annotated and observed, and are the baselines fair? The paper's planners,
# the ablation's ipp arms (kNN, flow and the random control, from spread and
# from fixed starts) and the oracle on the same configs, with memory on (the
# default) and, for ipp + kNN and the small lawnmower, off. 5 missions of 60
# moves, 5 seeds, 1 torch thread per run.
#
# Arms (x 5 seeds = 85 runs):
#   big_lawnmower                     knn, spread                        1
#   small_lawnmower, memory on / off  knn, spread and fixed              2 + 2
#   ipp, memory on                    knn, flow, random; spread, fixed   6
#   ipp, memory off                   knn; spread and fixed              2
#   oracle                            knn, flow; spread and fixed        4
# The oracle on the random field is left out: it is no ceiling of anything,
# so the random control has no catch ratio. "Memory off" is the planner.params
# axis: ipp without memory_annotated and memory_prior, the small lawnmower
# without avoid_annotated ({} is every planner's defaults).
#
#   novelmap matrix examples/matrices/memory.yaml --dry-run
#   novelmap matrix examples/matrices/memory.yaml --workers 2 --resume
#   novelmap summarize runs/memory && novelmap report runs/memory
description: >-
  Mission memory: big and small lawnmower, ipp with kNN, flow and random
  novelty from spread and fixed starts, and the oracle on the same configs;
  memory on, and off for ipp + kNN and the small lawnmower; 5 missions, 5 seeds.
base: ../pipelines/default.yaml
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
  seed: [0, 1, 2, 3, 4]
exclude:
  # The lawnmowers do not read novelty: kNN only (their maps are kNN's).
  - {planner.name: [big_lawnmower, small_lawnmower], novelty.name: [flow, random]}
  - {planner.name: big_lawnmower, missions.start: fixed}
  - {planner.name: oracle, novelty.name: random}
  # Each "memory off" setting belongs to one planner; ipp's only with kNN.
  - {planner.name: [big_lawnmower, small_lawnmower, oracle],
     planner.params: {memory_annotated: false, memory_prior: false}}
  - {planner.name: ipp, planner.params: {memory_annotated: false, memory_prior: false},
     novelty.name: [flow, random]}
  - {planner.name: [big_lawnmower, ipp, oracle], planner.params: {avoid_annotated: false}}
# The random control draws its field from its own seed parameter: tie it to
# the run's seed so that the seeds average over fields.
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
  - {novelty.name: random, seed: 3, novelty.params.seed: 3}
  - {novelty.name: random, seed: 4, novelty.params.seed: 4}
output: runs/memory
