# The geometry-only filter on the synthetic scenes (predict: [ego]), as recipes/cityscapes/ablations/geom_only.
extends: mcds_vss.yaml

model:
  flow_head: null
  predict:
    - {name: ego, args: {depth_stride: 1}}  # the level stage 1 trains, pooled to the state grid

stages:
  - {name: residual_flow, skip: true}

output:
  dir: runs/synthetic/geom_only
