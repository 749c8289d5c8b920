# Stability (issue 14), the hardest case of the memory matrix: the small
# lawnmower without avoid_annotated from spread starts, whose pool gains
# grass and trees every mission while its sand stays in one or two cells.
# There 2 of 5 runs forgot a class (sand 0.69 -> 0.00, 0.73 -> 0.00). The
# same runs with today's training and with the fix of stability.yaml.
#
# Arms (x 5 seeds = 10 runs):
#   before       {class_weights: none, val_split: random}   (the default before RESULTS_VERSION 4)
#   fixed        {}   (the default since RESULTS_VERSION 4)
# Run on RESULTS_VERSION 3 as stability.yaml was (the same computations).
#
#   novelmap matrix examples/matrices/stability-hard.yaml --workers 2 --resume
description: >-
  Stability, hardest case: the small lawnmower without avoid_annotated,
  today's training against the class-aware split with square-root class
  weights; 5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  threads: 1
  planner.name: small_lawnmower
  planner.params.avoid_annotated: false
axes:
  segmenter.params:
    - {class_weights: none, val_split: random}
    - {}
  seed: [0, 1, 2, 3, 4]
output: runs/stability-hard
