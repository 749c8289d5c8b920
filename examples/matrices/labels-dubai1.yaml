# Labels that count (issue 23): at equal labels (20 annotated images per mission,
# 5 missions, 100 in all), which acquisition rule gets the best map, flying ipp
# and the random walk, against the references: random_pool (20 cells a mission
# drawn uniformly from the whole survey, no flight), the ceiling (the segmenter
# trained on every survey cell, once) and the oracle (plans on every cell's kNN
# novelty). Dubai tile 1 as the survey, tile 3 as the calibration map, kNN
# novelty for the planners, spread starts, 1 torch thread per run. The seed axis comes first, so a partial matrix holds
# every arm at its first seeds: 20 runs a seed, 100 in all.
#
#   python examples/dubai/assemble.py ../shared/data/dubai-dev/tileN runs/dubai/tileN   # N = 1 and 3, once
#   novelmap matrix examples/matrices/labels-dubai1.yaml --dry-run
#   novelmap matrix examples/matrices/labels-dubai1.yaml --workers 2 --resume
#   novelmap summarize runs/labels-dubai1 && novelmap report runs/labels-dubai1
description: >-
  Every acquisition rule with ipp and with the random walk, the small lawnmower,
  the oracle, random_pool and the ceiling, at 20 labels per mission; 5 missions,
  5 seeds, Dubai tile 1 (tile 3 the calibration map).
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
  seed: [0, 1, 2, 3, 4]
  missions.candidates: [flown, survey]
  planner.name: [ipp, random_walk, small_lawnmower, oracle]
  acquisition.name:
    [novelty_diversity, random, entropy, margin, bald, coreset, class_balance, badge]
exclude:
  # Over the whole survey only the lawnmower's row (its flight does not matter there):
  - {missions.candidates: survey, planner.name: [ipp, random_walk, oracle]}
  # ... with the random rule (random_pool) and the default rule (made the ceiling below).
  - missions.candidates: survey
    acquisition.name: [entropy, margin, bald, coreset, class_balance, badge]
  # The small lawnmower and the oracle with the default rule only.
  - planner.name: [small_lawnmower, oracle]
    missions.candidates: flown
    acquisition.name: [random, entropy, margin, bald, coreset, class_balance, badge]
include:
  # The ceiling: every survey cell annotated in one mission, no budget.
  - missions.candidates: survey
    planner.name: small_lawnmower
    acquisition.name: novelty_diversity
    missions.annotation_budget: null
    missions.count: 1
output: runs/labels-dubai1
