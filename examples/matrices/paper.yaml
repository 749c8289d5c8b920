# The paper's comparison: two lawnmower baselines and the novelty-driven
# potential-field planner (ipp) with kNN novelty, 5 missions, 5 seeds each,
# on the built-in synthetic world: 15 runs.
#
#   novelmap matrix examples/matrices/paper.yaml --dry-run   # list and validate
#   novelmap matrix examples/matrices/paper.yaml             # run (add --resume to continue)
#   novelmap summarize runs/paper && novelmap report runs/paper
description: >-
  Big lawnmower, small lawnmower and the potential-field planner (ipp) with kNN
  novelty on the built-in synthetic world; 5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  novelty.name: knn
  missions.count: 5
axes:
  planner.name: [big_lawnmower, small_lawnmower, ipp]
  seed: [0, 1, 2, 3, 4]
output: runs/paper
