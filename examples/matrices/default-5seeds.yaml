# The default pipeline (examples/pipelines/default.yaml: ipp + kNN at conv1_2,
# mission memory on) over 5 seeds, one thread per run: the accuracy reference
# for speed work. A change that makes a mission cycle cheaper must keep the
# per-mission mIoU of these runs within their seed-to-seed spread.
#
#   novelmap matrix examples/matrices/default-5seeds.yaml --workers 2
#   novelmap summarize runs/default-5seeds
description: >-
  The default pipeline (ipp + kNN at conv1_2) on the built-in synthetic world,
  5 missions, seeds 0-4, one torch thread per run.
base: ../pipelines/default.yaml
set:
  threads: 1
axes:
  seed: [0, 1, 2, 3, 4]
output: runs/default-5seeds
