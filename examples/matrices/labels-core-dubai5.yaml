# Labels that count (issue 23), the core arms: the default (ipp + novelty_diversity)
# against the references the goal names, random_pool and the random walk, with
# ipp + entropy and the small lawnmower beside them, all 5 seeds first. The
# runs are named and hashed exactly as in labels-dubai5.yaml and write into the same
# directory, so either matrix resumes the other's runs: this one gets the
# intervals of the goal first, labels-dubai5.yaml fills in the other arms after.
#
#   novelmap matrix examples/matrices/labels-core-dubai5.yaml --workers 1 --resume
#   novelmap summarize runs/labels-dubai5
description: >-
  The default (ipp + novelty_diversity), ipp + entropy, the random walk, the small
  lawnmower and random_pool at 20 labels per mission; 5 missions, 5 seeds, Dubai tile 5 (tile 1 the calibration map).
base: ../dubai/tile.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
  world.params.image: runs/dubai/tile5/image.png
  world.params.labels: runs/dubai/tile5/mask.png
  world.params.calibration_image: runs/dubai/tile1/image.png
  world.params.calibration_labels: runs/dubai/tile1/mask.png
  world.params.name: dubai-tile5
axes:
  seed: [0, 1, 2, 3, 4]
  missions.candidates: [flown, survey]
  planner.name: [ipp, random_walk, small_lawnmower]
  acquisition.name: [novelty_diversity, random, entropy]
exclude:
  # Over the whole survey only random_pool (the lawnmower's row with the random rule).
  - {missions.candidates: survey, planner.name: [ipp, random_walk]}
  - {missions.candidates: survey, acquisition.name: [novelty_diversity, entropy]}
  # Flown: ipp with the default rule and entropy, the others with the default rule.
  - {missions.candidates: flown, planner.name: ipp, acquisition.name: random}
  - {missions.candidates: flown, planner.name: [random_walk, small_lawnmower], acquisition.name: [random, entropy]}
output: runs/labels-dubai5
