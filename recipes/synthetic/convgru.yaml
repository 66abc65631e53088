# The unstructured ConvGRU filter on the synthetic scenes, as recipes/cityscapes/ablations/convgru.
extends: mcds_vss.yaml

model:
  flow_head: null
  predict: []
  fusion: {name: convgru}

stages:
  - {name: residual_flow, skip: true}
  - {name: ego_filter, skip: true}
  - {name: temporal, skip: true}
  - name: recurrent
    goal: ConvGRU fusion and segmentation decoder over clips
    frames: [-5, -4, -3, -2, -1, 0]
    losses: {segmentation: 1.0}
    trainable: [feature_fusion, segmentation_decoder]
    optimizer: {name: adam, lr: 1.0e-4}
    batch_size: 4
    steps: 1500

output:
  dir: runs/synthetic/convgru
