# The control on a real scene (issue 14): with today's training, is the kNN
# signal worth more than a random smooth field on Dubai tile 1? ipp with
# both, spread starts, 5 missions of 60 moves, 5 seeds. Seeds 0-2 are the
# computations of dubai-pretrain.yaml's "stability fix" arm (run there on
# RESULTS_VERSION 3 with the fix spelt out), which this matrix repeats.
#
#   python examples/dubai/assemble.py ../shared/data/dubai-dev runs/dubai   # once
#   novelmap matrix examples/matrices/dubai-control.yaml --workers 2 --resume
#   novelmap summarize runs/dubai-control
description: >-
  ipp + kNN against ipp + the random field on Dubai tile 1 (tile 3
  calibration) with today's training; 5 missions, 5 seeds.
base: ../dubai/tile.yaml
set:
  missions.count: 5
  threads: 1
  planner.name: ipp
axes:
  novelty.name: [knn, random]
  seed: [0, 1, 2, 3, 4]
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
  - {novelty.name: random, seed: 3, novelty.params.seed: 3}
  - {novelty.name: random, seed: 4, novelty.params.seed: 4}
output: runs/dubai-control
