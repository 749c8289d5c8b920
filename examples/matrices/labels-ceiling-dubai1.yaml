# Labels that count (issue 23): the ceiling of Dubai tile 1 alone, seed 0. Named and
# hashed exactly as the ceiling row of labels-dubai1.yaml, in a directory of its own
# (the core matrix owns runs/labels-dubai1): a run directory copied between the two
# is a complete run of either.
#
#   novelmap matrix examples/matrices/labels-ceiling-dubai1.yaml --workers 1 --resume
#   novelmap summarize runs/labels-ceiling-dubai1
description: >-
  The ceiling (every survey cell labelled, one mission), seed 0, Dubai tile 1.
base: ../dubai/tile.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
  world.params.image: runs/dubai/tile1/image.png
  world.params.labels: runs/dubai/tile1/mask.png
  world.params.calibration_image: runs/dubai/tile3/image.png
  world.params.calibration_labels: runs/dubai/tile3/mask.png
  world.params.name: dubai-tile1
axes:
  seed: [0]
  missions.candidates: [flown, survey]
  planner.name: [ipp, random_walk, small_lawnmower, oracle]
  acquisition.name:
    [novelty_diversity, random, entropy, margin, bald, coreset, class_balance, badge]
exclude:
  # Everything but the survey row of the lawnmower with the default rule, which the
  # include below makes the ceiling (as in labels-dubai1.yaml).
  - {missions.candidates: flown}
  - {missions.candidates: survey, planner.name: [ipp, random_walk, oracle]}
  - missions.candidates: survey
    acquisition.name: [random, entropy, margin, bald, coreset, class_balance, badge]
include:
  # The ceiling: every survey cell annotated in one mission, no budget.
  - missions.candidates: survey
    planner.name: small_lawnmower
    acquisition.name: novelty_diversity
    missions.annotation_budget: null
    missions.count: 1
output: runs/labels-ceiling-dubai1
