# Every number of the paper (NeurIPS 2023: "Implementation details", "Architecture", KPF
# appendix) and of 3DETR-m where the paper follows it (shared/REFMODEL.md).
name: paper
seed: 0
data:
  points: 32768            # N_P
  mask: predicted          # 'Ours': the segmentation model's mask; none: 'Ours-BG'; gt: an upper bound
  occupancy_points: 128    # per part: half uniform, a quarter per near-surface sigma
  shape_points: 512
  workers: 8
  augment: {depth_noise: true, scale: 0.15, rotate_deg: 30.0, color: true, mask_noise: true}
model:
  preenc_points: 2048      # N_P'
  preenc_radius: 0.2
  preenc_nsample: 64
  enc_dim: 256             # D_F
  enc_heads: 4
  enc_ffn: 128
  enc_layers: 3
  enc_dropout: 0.1
  mask_radius: [0.16, 0.64, 1.44]
  interim_points: 1024
  interim_radius: 0.4
  interim_nsample: 32
  dec_dim: 256
  dec_heads: 4
  dec_ffn: 256
  dec_layers: 6            # N_D
  refiner_layers: 2        # N_R
  dec_dropout: 0.1
  queries: 128             # N_q in training
  mlp_dropout: 0.3
  shape_dim: 128           # h
  embed_dim: 32            # z
  plane_resolution: 64
  unet_filters: 16         # 16, 32, 64
  unet_depth: 3
  point_hidden: 128        # five blocks of width 128
  point_blocks: 5
  c_dim: 32
  decoder_hidden: 128      # four FC layers of 128, leaky ReLU
  decoder_layers: 4
loss:
  match_weights: [8.0, 10.0, 1.0, 5.0]
  intra_weight: 0.1
train:
  batch: 26                # per GPU; the paper used two A100 40 GB: torchrun --nproc-per-node 2 (52 a step)
  epochs: 500
  lr: 9.0e-4
  min_lr: 1.0e-6
  warmup_epochs: 9
  weight_decay: 0.1
  grad_clip: 0.1
  amp: auto
infer:
  queries: 512             # N_q at test time
  runs: 10                 # N_Q
  iou_threshold: 0.25
  objectness_threshold: 0.25
  kiou_threshold: 0.5
  scaled_threshold: 0.1
  fusion_rounds: 3
  mesh_resolution: 64
  iso_level: 0.3775
segment:                   # the foreground model: DeepLabV3+ with a ResNeXt50-32x4d encoder, RGB + depth
  encoder: resnext50_32x4d
  width: 64
  decoder_channels: 256
  highres_channels: 48
  atrous_rates: [12, 24, 36]
  aspp_dropout: 0.5
  depth_max: 10.0
  image_scale: 1.0
  train:                   # AdamW + cosine as the detector (paper: 2 GPUs x 26, 500 epochs, about a day)
    batch: 26
    epochs: 500
    lr: 9.0e-4
    min_lr: 1.0e-6
    warmup_epochs: 9
    weight_decay: 1.0e-4
    grad_clip: 1.0
    amp: auto
