# Stability (issue 14): a class the segmenter has learnt must not be forgotten
# when more data arrives. Two causes were found in the memory matrix: the
# random validation split sometimes held out the only cells of a rare class
# for a whole fit, and unweighted cross-entropy let a class with under 1 % of
# the pool's pixels vanish when a mission added many cells of common ones.
# The fix: a class-aware split (val_split: by_class) and square-root
# inverse-frequency class weights. The paper's three planners, 5 missions
# of 60 moves, 5 seeds, 1 torch thread.
#
# Arms (x 5 seeds = 30 runs):
#   training     segmenter.params
#   before       {class_weights: none, val_split: random}   (the default before RESULTS_VERSION 4)
#   fixed        {}   (the default since RESULTS_VERSION 4)
# It ran on RESULTS_VERSION 3, where {} was "before" (the memory matrix's
# spread-start kNN runs, reused) and the fix was spelt out; the computations
# are the same, the run names and hashes are not.
#
#   novelmap matrix examples/matrices/stability.yaml --dry-run
#   novelmap matrix examples/matrices/stability.yaml --workers 2 --resume
#   novelmap summarize runs/stability && novelmap report runs/stability
description: >-
  Stability: ipp + kNN, small and big lawnmower with today's training and
  with the class-aware validation split and square-root class weights;
  5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  threads: 1
axes:
  planner.name: [ipp, small_lawnmower, big_lawnmower]
  segmenter.params:
    - {class_weights: none, val_split: random}
    - {}
  seed: [0, 1, 2, 3, 4]
output: runs/stability
