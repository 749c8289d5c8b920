# Trusted features on a real scene (issue 14): Dubai tile 1 as the survey,
# tile 3 as the calibration epoch, which is also the unlabelled imagery the
# encoder is pretrained on (contrastive, 300 steps, frozen). Besides it, the
# stability fix of the training (class-aware validation split, square-root
# class weights) on the from-scratch network. ipp with kNN and with the
# random field (is the novelty signal worth more than chance?) and the small
# lawnmower, from spread starts; 5 missions of 60 moves, 3 seeds.
#
# Arms (x 3 seeds = 27 runs):
#   training          segmenter.params
#   before            {class_weights: none, val_split: random}   (the default before RESULTS_VERSION 4)
#   frozen            contrastive pretraining on tile 3, freeze: encoder, trained as before
#   stability fix     {}   (the default since RESULTS_VERSION 4)
# Run on RESULTS_VERSION 3, where {} was "before" (dubai-memory-core.yaml's
# runs, reused) and the fix was spelt out; the computations are the same.
#
#   python examples/dubai/assemble.py ../shared/data/dubai-dev runs/dubai   # once
#   novelmap matrix examples/matrices/dubai-pretrain.yaml --workers 2 --resume
#   novelmap summarize runs/dubai-pretrain && novelmap report runs/dubai-pretrain
description: >-
  Pretrained frozen encoder and the stability fix on Dubai tile 1 (tile 3
  calibration and pretraining imagery): ipp + kNN, ipp + random, small
  lawnmower; 5 missions, 3 seeds.
base: ../dubai/tile.yaml
set:
  missions.count: 5
  threads: 1
axes:
  planner.name: [ipp, small_lawnmower]
  novelty.name: [knn, random]
  segmenter.params:
    - {class_weights: none, val_split: random}
    - {pretrain_objective: contrastive, freeze: encoder, class_weights: none, val_split: random}
    - {}
  seed: [0, 1, 2]
exclude:
  - {planner.name: small_lawnmower, novelty.name: random}
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
output: runs/dubai-pretrain
