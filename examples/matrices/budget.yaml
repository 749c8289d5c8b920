# Every planner at an annotation budget of 20 images per mission
# (missions.annotation_budget: of a mission's new cells only 20 are annotated,
# the most novel under a spatial diversity penalty; mission 1 spreads them
# along the path). kNN novelty, spread starts, 5 missions of 60 moves, 5 seeds,
# 1 torch thread per run: 5 planners x 5 seeds = 25 runs.
#
# The same configs without the budget are memory.yaml's start=spread, kNN arms
# (random_walk aside): compare the two summaries at equal labelled images.
#
#   novelmap matrix examples/matrices/budget.yaml --dry-run
#   novelmap matrix examples/matrices/budget.yaml --workers 2 --resume
#   novelmap summarize runs/budget && novelmap report runs/budget
description: >-
  Big lawnmower, small lawnmower, random walk, ipp and the oracle with kNN
  novelty, 20 annotated images per mission; 5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
axes:
  planner.name: [big_lawnmower, small_lawnmower, random_walk, ipp, oracle]
  seed: [0, 1, 2, 3, 4]
output: runs/budget
