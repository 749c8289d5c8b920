# Labels that count (issue 23): the ceiling alone, the segmenter trained on every
# survey cell, all labelled, in one mission, for each seed; named and hashed as in
# labels.yaml (whose include it is); its own directory, since the two matrices share
# no run (a matrix resumes only into a directory holding some of its own runs).
#
#   novelmap matrix examples/matrices/labels-ceiling.yaml --workers 1 --resume
description: >-
  The ceiling (every survey cell labelled, one mission) for each seed, the synthetic world.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
axes:
  seed: [0, 1, 2, 3, 4]
  missions.candidates: [flown, survey]
  planner.name: [ipp, random_walk, small_lawnmower, oracle]
  acquisition.name:
    [novelty_diversity, random, entropy, margin, bald, coreset, class_balance, badge]
exclude:
  # Everything but the survey row of the lawnmower with the default rule, which the
  # include below makes the ceiling (as in labels.yaml).
  - {missions.candidates: flown}
  - {missions.candidates: survey, planner.name: [ipp, random_walk, oracle]}
  - missions.candidates: survey
    acquisition.name: [random, entropy, margin, bald, coreset, class_balance, badge]
include:
  - missions.candidates: survey
    planner.name: small_lawnmower
    acquisition.name: novelty_diversity
    missions.annotation_budget: null
    missions.count: 1
output: runs/labels-ceiling
