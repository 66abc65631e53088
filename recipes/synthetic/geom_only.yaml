# The geometry-only filter on the synthetic scenes (predict: [ego]), as recipes/cityscapes/ablations/geom_only.
extends: mcds_vss.yaml

model:
  flow_head: null
  predict:
    - {name: ego}

stages:
  - {name: residual_flow, skip: true}

output:
  dir: runs/synthetic/geom_only
