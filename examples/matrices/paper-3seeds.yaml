# The first three seeds of paper.yaml, in the same directory: what fits in one
# working session on 2 cores. Its runs are exactly paper.yaml's runs for seeds
# 0-2 (same names, same config hashes), so
#   novelmap matrix examples/matrices/paper.yaml --resume
# afterwards runs only seeds 3 and 4.
description: >-
  Big lawnmower, small lawnmower and ipp with kNN novelty on the built-in
  synthetic world; 5 missions; seeds 0-2 of the paper matrix.
base: ../pipelines/default.yaml
set:
  novelty.name: knn
  # The paper's layer. The default is conv1_2 since deeper layers of our
  # from-scratch FCN score unseen classes as familiar (docs/results.md).
  novelty.params.layer: conv5_1
  missions.count: 5
axes:
  planner.name: [big_lawnmower, small_lawnmower, ipp]
  seed: [0, 1, 2]
output: runs/paper
