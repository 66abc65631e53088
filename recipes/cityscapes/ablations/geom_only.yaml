# Ablation "+ Geom-Only" (paper table "filter designs"; Wagner et al., 2018): only the static scene is modelled,
# the state is moved by depth and ego-motion (predict: [ego]); no residual flow decoder.
extends: ../mcds_vss_r18.yaml

model:
  flow_head: null
  predict:
    - {name: ego, args: {depth_stride: 1}}  # the level stage 1 trains, pooled to the state grid

stages:
  - {name: residual_flow, skip: true}

output:
  dir: runs/cityscapes/ablations/geom_only
