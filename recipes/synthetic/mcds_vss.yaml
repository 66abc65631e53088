# MCDS-VSS on the synthetic street scenes, small enough to train all four stages on a 2-core CPU in under 30 minutes.
# The paper's model families at 64x128: a DeepLabV3+ encoder with a ResNet10-T backbone (timm `resnet10t` up to its
# stride-8 stage, no dilation) and a 64-channel state on an 8x16 grid; the paper's depth decoder and update gate,
# narrower; an ego-motion filter that reads pixels (`pixels`: monodepth2's pose network with a recurrent camera
# state) and moves as a car does; a residual flow decoder that reads pixels (`pixels`: RAFT-small between the
# ego-warped frame and the current one, at stride 4, refining OpenCV's DIS flow between them). 64x128, the batch
# sizes and the step counts were chosen by measured cost (docs/results.md, "Frame size and batch").
# Loss weights: the paper's lambda_D = 2, lambda_Reg = 1e-5 and lambda_TC = 1. Learning rates follow the paper's
# ratios between stages but stages 2 and 3's (below). The flow teacher is the data's ground truth: the exact flow
# from the ego-warped frame to the current one, as the paper's RAFT between them. Stage 1 renders the anchor by
# monodepth2's backward warp, not the paper's forward one: half the cost of a step, as accurate over two seeds
# (docs/results.md, "Backward view synthesis").
seed: 0
device: auto

model:
  num_classes: 19
  min_depth: 0.1
  max_depth: 100.0
  backbone:
    name: deeplabv3plus
    args: {model: resnet10t, out_index: 2, output_stride: 8, aspp_channels: 64, atrous_rates: [2, 4, 6]}
  seg_head:
    name: deeplabv3plus
    args: {low_level_channels: 24, channels: 64}
  depth_head:
    name: mcds_vss
    args: {channels: [32, 32, 16, 16, 8]}
  # reads the frames: from the 8x16 state grid alone the rotation was not learned; moves as a car does (the sideways
  # translation follows from the turn): with six free numbers a sideways translation stood in for part of the yaw
  # (docs/results.md, "A camera on a car")
  pose_head:
    name: pixels
    args: {channels: [32, 64, 64, 128, 128], camera_channels: 128, motion: vehicle}
  # compares the ego-warped frame with the current one, as the teacher does: the misalignment left on moving objects
  # is a fifth of a state cell, which the paper's decoder over (s_ego, h_t) hardly saw (docs/results.md, "A residual
  # flow decoder that reads pixels"); starts from OpenCV's DIS flow between the two frames, which finds in them what
  # 600 steps of RAFT from zero did not (docs/results.md, "A classical flow as the decoder's start"); one refinement
  # of that start is as good as two and costs two thirds (docs/results.md, "One refinement of the classical start");
  # DIS on patches of 12 every 4 px, not 8 every 3: closer to the truth on training sequences, at the same cost
  # (docs/results.md, "DIS's own settings")
  flow_head:
    name: pixels
    args: {stride: 4, encoder_channels: [16, 16, 32, 32], feature_channels: 64, hidden_channels: 48,
           context_channels: 32, corr_levels: 4, corr_radius: 3, iterations: 1,
           initial_flow: {name: opencv_dis, args: {finest_scale: 0, patch_size: 12, patch_stride: 4}}}
  predict:
    - {name: ego, args: {depth_stride: 1}}  # the level stage 1 trains, pooled to the state grid
    - {name: object}
  fusion: {name: gate}
  # not in the paper: the decoder's stride-4 skip is filtered too, moved by the predict steps. At 64x128 it decides
  # what flickers; TC +3.5 / +3.8 on the shared classes, mIoU +0.5 / 0.0, for two seeds (docs/results.md, "Filtering
  # the decoder's skip too")
  skip_memory: 0.3

data:
  dataset:
    name: synthetic
    args: {size: [64, 128], augmentation: {hflip: true, color_jitter: null}}  # mirrored turns (docs/results.md)
  train_split: train
  val_split: val
  num_workers: 0

stages:
  - name: geometry
    goal: segmentation and self-supervised depth and ego-motion (eqs. 2-4)
    frames: [-2, 0, 2]  # twice the parallax of neighbours: abs-rel 0.25, not 0.37, after 750 steps (docs/results.md)
    view_synthesis: backward  # the anchor's depth; the sources are not encoded
    # smoothness = lambda_D * lambda_Reg, of the inverse depth; monodepth2's lambda_Reg = 1e-3 learned worse depth for
    # two seeds (docs/results.md, "Smoothness of the inverse depth")
    losses: {segmentation: 1.0, photometric: 2.0, smoothness: 2.0e-5}
    trainable: [image_encoder, motion_encoder, motion_update, ego_motion_decoder, depth_decoder,
                segmentation_decoder]
    optimizer: {name: adam, lr: 5.0e-4}
    schedule: {name: step, step_size: 2400, gamma: 0.4}  # 2e-4 for the last 400 steps, after depth locked in
    batch_size: 8
    steps: 2800  # 3400 learned no better depth (docs/results.md, "Faster steps")
    # a flat inverse depth at step 300 (its smoothness term 1e-5 to 5e-4, where runs that lock in have 0.026-0.082)
    # starts stage 1 again with another order of clips (docs/results.md, "How reliably stage 1 locks in")
    lock_in: {step: 300, min_smoothness: 0.005, attempts: 3}
  - name: residual_flow
    goal: distillation of object motion (eq. 5)
    frames: [-1, 0]
    losses: {residual_flow: 1.0}
    # motion-balanced: with it the paper's decoder learned more than zero flow; this decoder learns as much from
    # either (0.74x and 0.75x of zero, docs/results.md "The residual flow on its decoder's grid")
    flow_loss: {moving_threshold: 0.5}
    trainable: [residual_flow_decoder]
    # a third of the paper's ratio to stage 1: from the classical start 3e-4 added error on the evaluation's
    # sequences (docs/results.md, "A classical flow as the decoder's start")
    optimizer: {name: adam, lr: 1.0e-4}
    batch_size: 8
    # half of the 600 that learned 0.45x of zero: 0.45x again, and 125 s that the budget needs on the machine whose
    # kernels are AVX2 (docs/results.md, "Decoding only what a stage reads, and a shorter stage 2")
    steps: 300
    # the flow from x^_t, the frame moved by the filter's own ego warp, to x_t: what that warp leaves to undo; the
    # true object motion alone is not what the decoder sees where depth is wrong (docs/results.md)
    flow_teacher: {name: ground_truth, args: {kind: flow}}
  - name: ego_filter
    goal: ego-motion filter over clips (eq. 9)
    # 12 frames, not 6: the camera state runs longer, as over the evaluation's 30 frames; lower pose errors in 4
    # of 4 runs (docs/results.md, "Stage 3 on longer clips")
    frames: [-11, -10, -9, -8, -7, -6, -5, -4, -3, -2, -1, 0]
    losses: {ego_photometric: 1.0}
    trainable: [motion_encoder, motion_update, ego_motion_decoder]
    # twice stage 1's rate (the paper's is 0.4 times), annealed: in 140 steps 1e-4 left the camera state drifting
    # sideways over 30 frames; 1e-3 with the cosine lowers both pose errors for both seeds (docs/results.md, "The
    # camera state drifts sideways")
    optimizer: {name: adam, lr: 1.0e-3}
    schedule: {name: cosine}
    batch_size: 4
    steps: 140
  - name: temporal
    goal: feature fusion and segmentation decoder, temporal integration (eq. 10)
    frames: [-5, -4, -3, -2, -1, 0]
    losses: {segmentation: 1.0, temporal_consistency: 1.0}
    trainable: [feature_fusion, segmentation_decoder]
    optimizer: {name: adam, lr: 1.0e-4}
    schedule: {name: cosine}  # more consistent than a constant rate for three of three seeds (docs/results.md)
    batch_size: 4
    steps: 300

eval:
  split: val
  frames: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28,
           29]  # whole sequences, the filter online over each
  flow_teacher: {name: ground_truth, args: {kind: flow}}

output:
  dir: runs/synthetic/mcds_vss
