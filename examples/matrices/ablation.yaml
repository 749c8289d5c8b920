# Ablation of the potential-field planner (ipp): four novelty estimators, and
# start positions spread over the map versus one fixed start; 5 seeds each:
# 4 x 2 x 5 = 40 runs.
#
# To compare the share of high-novelty cells caught with its ceiling, make the
# planner an axis with the oracle (it sees every cell's novelty under the same
# model): drop planner.name from `set` and add `planner.name: [ipp, oracle]` to
# `axes` (80 runs). `novelmap summarize` pairs each run with the oracle run of
# the same config.
description: >-
  The ipp planner with kNN, normalizing-flow, max-softmax and random novelty,
  from spread versus fixed start positions; 5 seeds.
base: ../pipelines/default.yaml
set:
  planner.name: ipp
axes:
  novelty.name: [knn, flow, softmax, random]
  missions.start: [spread, fixed]
  seed: [0, 1, 2, 3, 4]
# The random control draws its field from its own seed parameter: tie it to
# the run's seed so that the seeds average over fields, not over training
# noise alone (seed 0 is the parameter's default).
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
  - {novelty.name: random, seed: 3, novelty.params.seed: 3}
  - {novelty.name: random, seed: 4, novelty.params.seed: 4}
output: runs/ablation
