# The per-frame model on the synthetic scenes (stage 1 only, no filter), as recipes/cityscapes/ablations/per_frame.
extends: mcds_vss.yaml

model:
  flow_head: null
  predict: []
  fusion: {name: replace}

stages:
  - {name: residual_flow, skip: true}
  - {name: ego_filter, skip: true}
  - {name: temporal, skip: true}

output:
  dir: runs/synthetic/per_frame
