# Trusted features (issue 14): do the missions gain from an encoder pretrained
# without labels on the imagery a user has before flying (the calibration
# epoch), frozen or fine-tuned, against today's from-scratch default? The
# paper's three planners, 5 missions of 60 moves, 5 seeds, 1 torch thread.
#
# Arms (x 5 seeds = 40 runs):
#   encoder      segmenter.params
#   scratch      {}                                                  (the default)
#   frozen       contrastive pretraining, freeze: encoder
#   fine-tuned   contrastive pretraining, every layer trained        (ipp only)
#   fine-tuned, with the training of RESULTS_VERSION 4               (ipp only)
# The lawnmowers' fine-tuned arms were left out to fit the session's 2 cores.
# The first three arms train as the default did before RESULTS_VERSION 4
# (unweighted classes, random validation split), the training they ran with on
# RESULTS_VERSION 3; the scratch arm was the memory matrix's spread-start kNN
# runs. The fourth trains as the default does now (square-root class weights,
# class-aware split; spelt out when it ran on RESULTS_VERSION 3).
#
#   novelmap matrix examples/matrices/pretrain.yaml --dry-run
#   novelmap matrix examples/matrices/pretrain.yaml --workers 2 --resume
#   novelmap summarize runs/pretrain && novelmap report runs/pretrain
description: >-
  Pretrained encoder: ipp + kNN, small and big lawnmower with the fcn from
  scratch, with a contrastively pretrained frozen encoder and with the same
  encoder fine-tuned; 5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  threads: 1
axes:
  planner.name: [ipp, small_lawnmower, big_lawnmower]
  segmenter.params:
    - {class_weights: none, val_split: random}
    - {pretrain_objective: contrastive, freeze: encoder, class_weights: none, val_split: random}
    - {pretrain_objective: contrastive, class_weights: none, val_split: random}
    - {pretrain_objective: contrastive}
  seed: [0, 1, 2, 3, 4]
exclude:
  - {planner.name: [small_lawnmower, big_lawnmower],
     segmenter.params: {pretrain_objective: contrastive, class_weights: none, val_split: random}}
  - {planner.name: [small_lawnmower, big_lawnmower], segmenter.params: {pretrain_objective: contrastive}}
output: runs/pretrain
