# The flow-only filter on the synthetic scenes, as recipes/cityscapes/ablations/flow_only: the flow decoder is
# distilled from the ground-truth optical flow between consecutive frames.
extends: mcds_vss.yaml

model:
  predict:
    - {name: flow}

stages:
  - name: residual_flow
    goal: distillation of the optical flow between consecutive frames
    flow_teacher: {name: ground_truth, args: {kind: flow}}
    flow_loss: {moving_threshold: null}  # every pixel moves with the camera: the paper's plain L1
    steps: 250
  - {name: ego_filter, skip: true}

output:
  dir: runs/synthetic/flow_only
