# Labels that count (issue 23): does planning on the rule's value pay? The
# oracle sees every survey cell; with `missions.plan_on: acquisition` it plans
# on the entropy rule's value of each unannotated cell (the segmenter's doubt)
# instead of its kNN novelty. Both arms annotate by entropy, 20 labels per
# mission, 5 missions, 5 seeds, the synthetic world.
#
#   novelmap matrix examples/matrices/labels-plan-on.yaml --workers 1 --resume
#   novelmap summarize runs/labels-plan-on
description: >-
  The oracle annotating by entropy, planning on kNN novelty or on the entropy
  rule's value of every cell; 20 labels per mission, 5 missions, 5 seeds.
base: ../pipelines/default.yaml
set:
  missions.count: 5
  missions.annotation_budget: 20
  threads: 1
  planner.name: oracle
  acquisition.name: entropy
axes:
  seed: [0, 1, 2, 3, 4]
  missions.plan_on: [novelty, acquisition]
output: runs/labels-plan-on
