# Labels that count (issue 23): labels-core.yaml with the oracle's row of labels.yaml
# added (the oracle planning on every cell's kNN novelty, with the default rule),
# all 5 seeds. Runs are named and hashed exactly as in labels.yaml and write into
# the same directory, so resuming after labels-core.yaml runs only the oracle's.
#
#   novelmap matrix examples/matrices/labels-oracle.yaml --workers 1 --resume
#   novelmap summarize runs/labels
description: >-
  The default (ipp + novelty_diversity), ipp + entropy, the random walk, the small
  lawnmower, random_pool and the oracle at 20 labels per mission; 5 missions, 5 seeds,
  the synthetic world.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
axes:
  seed: [0, 1, 2, 3, 4]
  missions.candidates: [flown, survey]
  planner.name: [ipp, random_walk, small_lawnmower, oracle]
  acquisition.name: [novelty_diversity, random, entropy]
exclude:
  # Over the whole survey only random_pool (the lawnmower's row with the random rule).
  - {missions.candidates: survey, planner.name: [ipp, random_walk, oracle]}
  - {missions.candidates: survey, acquisition.name: [novelty_diversity, entropy]}
  # Flown: ipp with the default rule and entropy, the others with the default rule.
  - {missions.candidates: flown, planner.name: ipp, acquisition.name: random}
  - missions.candidates: flown
    planner.name: [random_walk, small_lawnmower, oracle]
    acquisition.name: [random, entropy]
output: runs/labels
