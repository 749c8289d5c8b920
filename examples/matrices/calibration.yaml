# Where the thresholds come from (issue 13's "where does the chain break").
# In memory.yaml, alpha and beta are quartiles of the novelty of the
# calibration epoch (the same site in another season). The model is trained
# on the survey, so the calibration cells are all more novel than the
# survey's: with kNN, after mission 1 almost every survey cell is below alpha
# and none above beta, and with flow none ever is above beta. ipp then plans
# on a map it reads as uniformly familiar. This matrix runs the same ipp +
# kNN arms (and the oracle, for the catch ratio) without the calibration
# epoch, so alpha and beta come from the pool cells the segmenter held out
# of training (survey cells, not trained on). Compare with memory.yaml's
# arms of the same config. 3 arms x 5 seeds = 15 runs, 1 torch thread each.
#
#   novelmap matrix examples/matrices/calibration.yaml --workers 2 --resume
#   novelmap summarize runs/calibration
description: >-
  ipp + kNN from spread and fixed starts and the oracle, with alpha and beta
  from held-out survey cells instead of the calibration epoch; 5 missions,
  5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  threads: 1
  world.params.calibration: false
axes:
  planner.name: [ipp, oracle]
  missions.start: [spread, fixed]
  seed: [0, 1, 2, 3, 4]
exclude:
  - {planner.name: oracle, missions.start: fixed}
output: runs/calibration
