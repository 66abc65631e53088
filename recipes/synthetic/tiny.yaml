# A tiny MCDS-VSS for tests and smoke runs: every module of the synthetic recipe, narrowed (resnet10t up to its
# stride-8 stage, 16-channel state; under 0.4M parameters a module, `filterkit summary`), 64x128 frames (8x16 state
# grid: 2 correlation levels), a few steps per stage.
extends: mcds_vss.yaml

model:
  backbone:
    args: {model: resnet10t, out_index: 2, aspp_channels: 16, atrous_rates: [1, 2, 3]}
  seg_head:
    args: {low_level_channels: 8, channels: 16}
  depth_head:
    args: {channels: [16, 16, 8, 8, 8]}
  pose_head:
    args: {channels: [8, 8, 8, 8, 8], camera_channels: 8}
  flow_head:
    args: {encoder_channels: [4, 4, 8, 8], feature_channels: 8, hidden_channels: 8, context_channels: 8, corr_levels: 2,
           iterations: 2}

data:
  dataset:
    args: {size: [64, 128], sequences: {train: 2, val: 1, test: 1}, frames_per_sequence: 8}

stages:
  - {name: geometry, batch_size: 2, steps: 2, lock_in: null}  # too few steps to check
  - {name: residual_flow, batch_size: 2, steps: 2}
  - {name: ego_filter, frames: [-5, -4, -3, -2, -1, 0], batch_size: 2, steps: 2}  # 6 of its sequences' 8 frames
  - {name: temporal, batch_size: 2, steps: 2}

eval:
  frames: [0, 1, 2, 3, 4, 5, 6, 7]

output:
  dir: runs/synthetic/tiny
