# Global planning (issue 24): the tour planner and ipp, each with and without a
# pass at altitude paid from the same battery, against the oracle, the random
# walk and the small lawnmower. The overview: altitude 12, before every
# mission, so each image covers 12 x 12 cells at 1/12 resolution; from a
# spread start (a quadrant centre) the pass images home's quadrant and costs
# the climb and descent, 11 of the mission's 60 moves. Every arm has the same
# battery, the overview's energy counted; 20 labels per mission, kNN novelty,
# 5 missions, seeds 0-2, 1 torch thread per run: 7 arms x 3 seeds = 21 runs,
# the seeds outermost so that every arm of seed 0 finishes first.
#
#   novelmap matrix examples/matrices/global.yaml --dry-run
#   nice -n 10 novelmap matrix examples/matrices/global.yaml --workers 1 --resume
#   novelmap summarize runs/global
description: >-
  tour and ipp with and without an overview at altitude 12 (paid from the
  battery), the oracle, the random walk and the small lawnmower; 20 labels
  per mission, 5 missions, 3 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
axes:
  seed: [0, 1, 2]
  planner.name: [tour, ipp, oracle, random_walk, small_lawnmower]
  missions.overview: [null, {altitude: 12, when: every}]
exclude:
  - {planner.name: oracle, missions.overview: {altitude: 12, when: every}}
  - {planner.name: random_walk, missions.overview: {altitude: 12, when: every}}
  - {planner.name: small_lawnmower, missions.overview: {altitude: 12, when: every}}
output: runs/global
