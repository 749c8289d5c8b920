# Labels that count (issue 23): the frozen embedder on a real world. ipp with the
# default rule (novelty_diversity on kNN novelty) and with core-set, both embedding
# with a copy of the fcn whose encoder keeps its seeded initial weights
# (embedding.source: frozen, freeze: encoder), at 20 labels per mission, 5 missions,
# seeds 0-2, Dubai tile 1 (tile 3 the calibration map). The same arms with the
# segmenter's own embeddings are in labels-core-dubai1.yaml / labels-dubai1.yaml.
#
#   novelmap matrix examples/matrices/labels-frozen-dubai1.yaml --workers 1 --resume
#   novelmap summarize runs/labels-frozen-dubai1
description: >-
  ipp + novelty_diversity and ipp + coreset embedding with a frozen, randomly initialised
  fcn encoder; 20 labels per mission, 5 missions, 3 seeds, Dubai tile 1 (tile 3 the calibration map).
base: ../dubai/tile.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
  embedding.source: frozen
  embedding.params.freeze: encoder
  world.params.image: runs/dubai/tile1/image.png
  world.params.labels: runs/dubai/tile1/mask.png
  world.params.calibration_image: runs/dubai/tile3/image.png
  world.params.calibration_labels: runs/dubai/tile3/mask.png
  world.params.name: dubai-tile1
axes:
  seed: [0, 1, 2]
  acquisition.name: [novelty_diversity, coreset]
output: runs/labels-frozen-dubai1
