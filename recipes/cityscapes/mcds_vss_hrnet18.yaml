# MCDS-VSS with an HRNetV2-W18 image encoder and segmentation head on Cityscapes sequences.
# Same filter and training as mcds_vss_r18.yaml (which it extends); the state is HRNetV2's 270 concatenated
# channels at stride 4, and the residual flow is estimated at stride 8 (an all-pairs correlation volume at
# stride 4 of a 1024x2048 frame would not fit in memory). Parameter table: `filterkit summary` and docs/model.md.
extends: mcds_vss_r18.yaml

model:
  backbone:
    name: hrnetv2
    args:
      model: hrnet_w18
      weights: null       # the paper starts from ImageNet: give the local timm hrnet_w18 weights file here
  seg_head: {name: hrnetv2}
  flow_head:
    args: {flow_stride: 8}

output:
  dir: runs/cityscapes/mcds_vss_hrnet18
