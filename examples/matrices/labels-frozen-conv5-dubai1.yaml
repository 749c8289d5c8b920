# Labels that count (issue 23): labels-frozen-dubai1.yaml with the frozen embedder
# read at conv5_1, the layer docs/results/embeddings.md found the steadiest for a
# frozen random encoder (kNN novelty for the default rule, the core-set rule's own
# embedding), instead of the default conv1_2.
#
#   novelmap matrix examples/matrices/labels-frozen-conv5-dubai1.yaml --workers 2 --resume
#   novelmap summarize runs/labels-frozen-conv5-dubai1
description: >-
  ipp + novelty_diversity and ipp + coreset embedding at conv5_1 with a frozen, randomly
  initialised fcn encoder; 20 labels per mission, 5 missions, 3 seeds, Dubai tile 1 (tile 3 the calibration map).
base: ../dubai/tile.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
  embedding.source: frozen
  embedding.params.freeze: encoder
  novelty.params.layer: conv5_1
  world.params.image: runs/dubai/tile1/image.png
  world.params.labels: runs/dubai/tile1/mask.png
  world.params.calibration_image: runs/dubai/tile3/image.png
  world.params.calibration_labels: runs/dubai/tile3/mask.png
  world.params.name: dubai-tile1
axes:
  seed: [0, 1, 2]
  acquisition.name: [novelty_diversity]
include:
  # core-set reads its own layer parameter (novelty_diversity has none).
  - {acquisition.name: coreset, acquisition.params.layer: conv5_1, seed: 0}
  - {acquisition.name: coreset, acquisition.params.layer: conv5_1, seed: 1}
  - {acquisition.name: coreset, acquisition.params.layer: conv5_1, seed: 2}
output: runs/labels-frozen-conv5-dubai1
