# Ablation "+ ConvGRU" (paper table "filter designs"; Siam et al., 2017): an unstructured recurrent filter.
# No predict step: s_t = ConvGRU(h_t, s_{t-1}), trained on clips after stage 1 with the segmentation loss (there is
# no propagated state to decode, so no L_TC).
extends: ../mcds_vss_r18.yaml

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
    optimizer: {name: adam, lr: 8.0e-5}
    batch_size: 4
    steps: 20000

output:
  dir: runs/cityscapes/ablations/convgru
