# MCDS-VSS with a DeepLabV3+ (ResNet18) image encoder and segmentation decoder on Cityscapes sequences.
# Model: paper appendix "Network Details" and the DeepLabV3+ parameter table (`filterkit summary RECIPE --paper
# deeplabv3plus_r18` compares).
# Training: paper table "training stages and hyper-parameters" (lr, batch, images per sequence) with
# lambda_D = 2, lambda_Reg = 1e-5 (photometric 2, smoothness 2 * 1e-5), lambda_TC = 1.
# Not in the paper, our choices: Adam, constant learning rates, the stage-1 frame spacing (1 frame) and the number
# of steps (estimated, unmeasured, from the reported training times: 40 h, 18 h, 8 h, 12 h on two A100), and the
# backbone's random initialisation unless model.backbone.args.weights names a local ImageNet weights file, from
# which the paper starts (docs/training.md, "The Cityscapes recipes and the paper's table").
seed: 0
device: auto

model:
  num_classes: 19
  min_depth: 0.1          # D_min, metres (appendix "Depth Decoder")
  max_depth: 100.0        # D_max
  backbone:
    name: deeplabv3plus
    args:
      model: resnet18
      output_stride: 8
      aspp_channels: 256
      atrous_rates: [12, 24, 36]
      weights: null       # the paper starts from ImageNet: give the local timm resnet18 weights file here
  seg_head:
    name: deeplabv3plus
    args: {low_level_channels: 48, channels: 256}
  depth_head:
    name: mcds_vss
    args: {channels: [256, 128, 64, 32, 16]}
  pose_head:
    name: mcds_vss
    args:
      motion_channels: [512, 512, 128]
      motion_kernels: [3, 3, 1]
      camera_channels: 256
      decoder_channels: [256, 256, 128, 128]
      output_scale: 0.01
  flow_head:
    name: lite_raft
    args: {feature_channels: 128, hidden_channels: 96, context_channels: 64, corr_levels: 4, corr_radius: 3,
           iterations: 12}
  predict:
    - {name: ego, args: {depth_stride: 1}}  # the level stage 1 trains, pooled to the state grid
    - {name: object}
  fusion:
    name: gate
    args: {depth: 2, bias_init: 0.0}

data:
  dataset:
    name: cityscapes
    args:
      root: data/cityscapes
      augmentation: {crop_scale: [0.5, 1.0], hflip: true}   # paper: colour jitter, mirroring, random crops
  train_split: train
  val_split: val
  num_workers: 8

stages:
  - name: geometry
    goal: segmentation and self-supervised depth and ego-motion (eqs. 2-4)
    frames: [-1, 0, 1]
    losses: {segmentation: 1.0, photometric: 2.0, smoothness: 2.0e-5}
    trainable: [image_encoder, motion_encoder, motion_update, ego_motion_decoder, depth_decoder,
                segmentation_decoder]
    optimizer: {name: adam, lr: 2.0e-4}
    batch_size: 12
    steps: 40000
  - name: residual_flow
    goal: distillation of object motion from RAFT (eq. 5)
    frames: [-1, 0]
    losses: {residual_flow: 1.0}
    trainable: [residual_flow_decoder]
    optimizer: {name: adam, lr: 1.0e-4}
    batch_size: 4
    steps: 60000
    flow_teacher:
      name: raft
      args: {model: raft_large, weights: weights/raft_large_C_T_SKHT_V2-ff5fadd5.pth}
  - name: ego_filter
    goal: ego-motion filter over clips (eq. 9)
    frames: [-5, -4, -3, -2, -1, 0]
    losses: {ego_photometric: 1.0}
    trainable: [motion_encoder, motion_update, ego_motion_decoder]
    optimizer: {name: adam, lr: 8.0e-5}
    batch_size: 8
    steps: 10000
  - name: temporal
    goal: feature fusion and segmentation decoder, temporal integration (eq. 10)
    frames: [-5, -4, -3, -2, -1, 0]
    losses: {segmentation: 1.0, temporal_consistency: 1.0}
    trainable: [feature_fusion, segmentation_decoder]
    optimizer: {name: adam, lr: 8.0e-5}
    batch_size: 4
    steps: 20000

eval:
  split: val
  # the whole snippet around its annotated frame (offset 0): the label is frame 20 of 30, with 19 frames of history
  frames: [-19, -18, -17, -16, -15, -14, -13, -12, -11, -10, -9, -8, -7, -6, -5, -4, -3, -2, -1, 0, 1, 2, 3, 4, 5, 6,
           7, 8, 9, 10]
  flow_teacher:
    name: raft
    args: {model: raft_large, weights: weights/raft_large_C_T_SKHT_V2-ff5fadd5.pth}
  # the paper scores TC on ETC's 100 snippets, mIoU on all 500: give ETC's list (data/list/cityscapes/
  # val_video_list_sam.lst of its repository) as `tc_sequences: PATH` to score TC so

output:
  dir: runs/cityscapes/mcds_vss_r18
