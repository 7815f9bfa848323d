# The paper's architecture at widths two CPU cores train in tens of minutes (configs/fitness.yaml,
# make fitness): between cpu-tiny and the paper. Same pieces: masked encoder with two set
# abstractions, decoder + refiner, 13 heads, tri-plane shape decoder; a fixed step budget.
name: cpu-small
seed: 0
data:
  points: 4096             # N_P (paper 32768): the frames are 320 x 180, ~50k valid pixels
  mask: predicted          # the segmentation model below; none: Ours-BG; gt: the upper bound
  occupancy_points: 128
  shape_points: 256
  workers: 1               # one loader process: decoding and augmenting overlap the model step
model:
  preenc_points: 512       # N_P' (paper 2048): the set abstraction's MLP over 512 x 32 neighbours is a third of the step
  preenc_nsample: 32
  enc_dim: 96
  enc_ffn: 96
  enc_layers: 3
  interim_points: 256
  interim_nsample: 16
  dec_dim: 96
  dec_ffn: 96
  dec_layers: 4            # N_D (paper 6)
  refiner_layers: 1        # N_R (paper 2)
  attention_dropout: 0.0   # the layers keep their dropout 0.1; on a CPU the attention-weight masks cost 3x the layer
  queries: 64              # N_q in training (paper 128)
  shape_dim: 64
  embed_dim: 32
  plane_resolution: 32
  unet_filters: 16
  unet_depth: 2
  point_hidden: 64
  point_blocks: 3
  c_dim: 32
  decoder_hidden: 64
  decoder_layers: 4
train:
  batch: 4
  epochs: 1000
  max_steps: 450           # the fixed budget: 1.4 to 1.5 s a step of 4 frames in each of two one-thread lanes, 11 to 12 min
  lr: 9.0e-4
  warmup_epochs: 1
  checkpoint_every: 50
  log_every: 10
infer:
  queries: 128             # N_q at test (paper 512)
  runs: 3                  # N_Q (paper 10)
  mesh_resolution: 32
segment:                   # as cpu-tiny's, at half the frames' 320 x 180 (0.5 s a step of 8 frames on 2 cores)
  encoder: resnet18
  width: 8
  decoder_channels: 32
  highres_channels: 16
  atrous_rates: [3, 6, 9]
  image_scale: 0.5
  train:
    batch: 8
    epochs: 1000
    max_steps: 300
    lr: 2.0e-3
    warmup_epochs: 1
    weight_decay: 1.0e-4
    grad_clip: 1.0
    checkpoint_every: 200
    log_every: 20
