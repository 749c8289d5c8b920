# Stability (issue 14): with the fixed training, is the novelty signal still
# worth no more than the random field (docs/results.md, the memory matrix)?
# ipp + random from spread starts, with the training before and after the
# fix; compare with stability.yaml's ipp + kNN. 5 missions, 5 seeds.
#
# Arms (x 5 seeds = 10 runs):
#   before       {class_weights: none, val_split: random}   (the default before RESULTS_VERSION 4)
#   fixed        {}   (the default since RESULTS_VERSION 4)
# Run on RESULTS_VERSION 3 as stability.yaml was (the same computations).
#
#   novelmap matrix examples/matrices/stability-random.yaml --workers 2 --resume
description: >-
  Stability and the control: ipp + the random field with today's training
  and with the class-aware split and square-root class weights; 5 missions,
  5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  threads: 1
  novelty.name: random
axes:
  segmenter.params:
    - {class_weights: none, val_split: random}
    - {}
  seed: [0, 1, 2, 3, 4]
# The random control draws its field from its own seed parameter: tie it to
# the run's seed so that the seeds average over fields (as memory.yaml does).
include:
  - {seed: 1, novelty.params.seed: 1}
  - {seed: 2, novelty.params.seed: 2}
  - {seed: 3, novelty.params.seed: 3}
  - {seed: 4, novelty.params.seed: 4}
output: runs/stability-random
