# Ablation "ResNet18 + SSL" (paper tables "filter designs" and "model ablation"): the per-frame model, trained for
# segmentation and self-supervised geometry (stage 1) and run without a filter (predict: [], s_t = h_t).
extends: ../mcds_vss_r18.yaml

model:
  flow_head: null
  predict: []
  fusion: {name: replace}

stages:
  - {name: residual_flow, skip: true}
  - {name: ego_filter, skip: true}
  - {name: temporal, skip: true}

output:
  dir: runs/cityscapes/ablations/per_frame
