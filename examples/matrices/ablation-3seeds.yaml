# Seeds 0-2 of ablation.yaml, in the same directory: what fits in one working
# session on 2 cores (24 runs). Its runs are exactly ablation.yaml's runs for
# seeds 0-2 (same names, same config hashes), so
#   novelmap matrix examples/matrices/ablation.yaml --resume
# afterwards runs only seeds 3 and 4.
description: >-
  The ipp planner with kNN, normalizing-flow, max-softmax and random novelty,
  from spread versus fixed start positions; seeds 0-2 of the ablation matrix.
base: ../pipelines/default.yaml
set:
  planner.name: ipp
axes:
  novelty.name: [knn, flow, softmax, random]
  missions.start: [spread, fixed]
  seed: [0, 1, 2]
# The random control draws its field from its own seed parameter: tie it to
# the run's seed so that the seeds average over fields, not over training
# noise alone (seed 0 is the parameter's default).
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
output: runs/ablation
