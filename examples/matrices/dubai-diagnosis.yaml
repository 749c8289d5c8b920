# Where does the chain break on real imagery? The oracle (planning on every
# cell's novelty under the current model) beside ipp, with kNN, flow and the
# random field, and the small lawnmower, at equal flight (energy 60, 5 missions)
# on the Dubai world of examples/dubai/tile.yaml (assemble tiles 1 and 3 first).
# 3 x 3 + 2 x 3 + 3 = 18 runs.
#
#   novelmap matrix examples/matrices/dubai-diagnosis.yaml --workers 2 --resume
#   novelmap summarize runs/dubai-diagnosis
description: >-
  Oracle versus ipp versus the small lawnmower on a real scene (Dubai tile 1,
  tile 3 as calibration), kNN, flow and random novelty; 5 missions, 3 seeds.
base: ../dubai/tile.yaml
set:
  missions.count: 5
  threads: 1
axes:
  planner.name: [small_lawnmower, ipp, oracle]
  novelty.name: [knn, flow, random]
  seed: [0, 1, 2]
exclude:
  - {planner.name: small_lawnmower, novelty.name: [flow, random]}
  - {planner.name: oracle, novelty.name: random}
include:
  - {novelty.name: random, seed: 1, novelty.params.seed: 1}
  - {novelty.name: random, seed: 2, novelty.params.seed: 2}
output: runs/dubai-diagnosis
