# Labels that count (issue 23), the oracle's row of labels.yaml alone: the
# oracle planning on every cell's kNN novelty, with the default rule, at 20
# labels per mission, all 5 seeds. Named and hashed exactly as in labels.yaml
# and writing into the same directory, so either matrix resumes the other's runs.
#
#   novelmap matrix examples/matrices/labels-oracle.yaml --workers 1 --resume
#   novelmap summarize runs/labels
description: >-
  The oracle (plans on every cell's kNN novelty) with the default rule at 20 labels
  per mission; 5 missions, 5 seeds, the synthetic world.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
axes:
  seed: [0, 1, 2, 3, 4]
  missions.candidates: [flown]
  planner.name: [oracle]
  acquisition.name: [novelty_diversity]
output: runs/labels
