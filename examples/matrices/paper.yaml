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
  # The paper's layer. The default is conv1_2 since deeper layers of our
  # from-scratch FCN score unseen classes as familiar (docs/results.md).
  novelty.params.layer: conv5_1
  missions.count: 5
axes:
  planner.name: [big_lawnmower, small_lawnmower, ipp]
  seed: [0, 1, 2, 3, 4]
output: runs/paper
