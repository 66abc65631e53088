# Ablation "+ Flow-Only" (paper table "filter designs"; Gadde et al., 2017): the state is moved by the optical flow
# between h_{t-1} and h_t, without depth or camera motion. The flow decoder is distilled from RAFT's flow between
# consecutive frames (stage residual_flow), there is no ego-motion filter to train, then fusion as in MCDS-VSS.
extends: ../mcds_vss_r18.yaml

model:
  predict:
    - {name: flow}

stages:
  - name: residual_flow
    goal: distillation of the optical flow between consecutive frames
  - {name: ego_filter, skip: true}

output:
  dir: runs/cityscapes/ablations/flow_only
