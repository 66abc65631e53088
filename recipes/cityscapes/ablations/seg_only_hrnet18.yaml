# Ablation "HRNetV2" (paper table "model ablation"): the HRNetV2-W18 encoder and segmentation head alone, trained for
# segmentation only and run per frame, as seg_only.yaml is for ResNet18.
extends: per_frame_hrnet18.yaml

model:
  depth_head: null
  pose_head: null

stages:
  - name: geometry
    goal: segmentation alone
    losses: {segmentation: 1.0, photometric: 0, smoothness: 0}
    trainable: [image_encoder, segmentation_decoder]

output:
  dir: runs/cityscapes/ablations/seg_only_hrnet18
