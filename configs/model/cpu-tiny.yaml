# Small widths and point counts: trains on 2 CPU cores (make train). Same architecture as the
# paper (masked encoder, decoder + refiner, 13 heads, tri-plane shape decoder), fewer of each.
name: cpu-tiny
seed: 0
data:
  points: 4096
  mask: predicted   # the segmentation model below (refmodel train-seg); none: Ours-BG; gt: the upper bound
  occupancy_points: 128
  shape_points: 256
  workers: 0
model:
  preenc_points: 512
  preenc_nsample: 32
  enc_dim: 64
  enc_ffn: 64
  enc_layers: 3
  interim_points: 256
  interim_nsample: 16
  dec_dim: 64
  dec_ffn: 64
  dec_layers: 3
  refiner_layers: 1
  queries: 32
  shape_dim: 32
  embed_dim: 16
  plane_resolution: 16
  unet_filters: 8
  unet_depth: 2
  point_hidden: 32
  point_blocks: 3
  c_dim: 16
  decoder_hidden: 32
  decoder_layers: 4
train:
  batch: 2
  epochs: 100
  max_steps: 300
  lr: 9.0e-4
  warmup_epochs: 2
  checkpoint_every: 100
  log_every: 10
infer:
  queries: 64
  runs: 3
  mesh_resolution: 32
segment:                # DeepLabV3+ on a narrow ResNet-18 at half resolution: trains on 2 cores in minutes
  encoder: resnet18
  width: 8
  decoder_channels: 32
  highres_channels: 16
  atrous_rates: [3, 6, 9]
  image_scale: 0.5
  train:
    batch: 4
    epochs: 100
    max_steps: 300
    lr: 2.0e-3
    warmup_epochs: 1
    weight_decay: 1.0e-4
    grad_clip: 1.0
    checkpoint_every: 100
    log_every: 10
