# Ablation "ResNet18" (paper table "model ablation"): the image encoder and segmentation decoder alone, trained for
# segmentation only (no self-supervised geometry) and run per frame.
extends: per_frame.yaml

model:
  depth_head: null
  pose_head: null

stages:
  - name: geometry
    goal: segmentation alone
    losses: {segmentation: 1.0, photometric: 0, smoothness: 0}
    trainable: [image_encoder, segmentation_decoder]

output:
  dir: runs/cityscapes/ablations/seg_only
