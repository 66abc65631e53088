# Ablation "HRNetV2 + SSL" (paper table "model ablation"): the HRNetV2-W18 per-frame model, trained for segmentation
# and self-supervised geometry (stage 1) and run without a filter, as per_frame.yaml is for ResNet18.
extends: ../mcds_vss_hrnet18.yaml

model:
  flow_head: null
  predict: []
  fusion: {name: replace}

stages:
  - {name: residual_flow, skip: true}
  - {name: ego_filter, skip: true}
  - {name: temporal, skip: true}

output:
  dir: runs/cityscapes/ablations/per_frame_hrnet18
