# The default pipeline: the paper's method (potential-field planner + kNN novelty)
# on the built-in synthetic world. Every key shown here has this value by default;
# `novelmap validate examples/pipelines/default.yaml --show` prints all of them,
# plugin parameters included, and `novelmap plugins` lists what else exists.
world:
  name: synthetic
  params:
    seed: 0
segmenter:
  name: fcn
novelty:
  name: knn             # k = 20 nearest labelled patch embeddings (fcn: conv1_2)
planner:
  name: ipp
missions:
  count: 5
  energy: 60            # cell moves per mission, the way home included
  start: spread         # quadrant centres, then cells far from earlier starts
  cell_size: 128
evaluation:
  map: survey
  quantiles: [0.25, 0.75]   # alpha and beta from the calibration map
seed: 0
output:
  dir: runs/default
