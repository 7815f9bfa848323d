# The paper's architecture at widths two CPU cores train in tens of minutes (configs/fitness.yaml,
# make fitness): between cpu-tiny and the paper. Same pieces: masked encoder with two set
# abstractions, decoder + refiner, 13 heads, tri-plane shape decoder; a fixed step budget.
name: cpu-small
seed: 0
data:
  points: 2048             # N_P (paper 32768): the frames are 320 x 180, ~50k valid pixels; half of 4,096 reaches
                           # the same loss in 0.46 of the step and scores no worse (docs/REFMODEL.md, issue 44)
  mask: predicted          # the segmentation model below; none: Ours-BG; gt: the upper bound
  occupancy_points: 64      # a part's occupancy samples a step: 64 learn as fast as 128 (benchmarks learning)
  shape_points: 256
  workers: 1               # one loader process: decoding and augmenting overlap the model step
model:
  preenc_points: 256       # N_P' (paper 2048): the set abstraction's MLP over its centres x neighbours was a third of the step
  preenc_nsample: 16        # neighbours of the first set abstraction: 0.82 of the step for 32, the same loss a step
  enc_dim: 96
  enc_ffn: 96
  enc_layers: 3
  interim_points: 128
  interim_nsample: 16
  dec_dim: 96
  dec_ffn: 96
  dec_layers: 2            # N_D (paper 6): 0.84 of the step for 4, the last layer's loss as low a step
  refiner_layers: 1        # N_R (paper 2)
  attention_dropout: 0.0   # the layers keep their dropout 0.1; on a CPU the attention-weight masks cost 3x the layer
  queries: 64              # N_q in training (paper 128)
  query_init: encoder      # not the paper's (zeros): a query starts from the encoder's feature at its point; at
                           # 450 steps test class-agnostic AP@50 8.3 / 7.6% for two seeds against 3.5 / 4.2 (FITNESS.md)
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
  lr: 1.8e-3               # twice 9e-4, and a warm-up of 20 steps whatever the frames (one epoch of 480 was 120):
  warmup_steps: 20         # the loss plateau is reached in 0.59 of the wall time (docs/REFMODEL.md, issue 44)
  checkpoint_every: 50
  log_every: 10
infer:
  queries: 128             # N_q at test (paper 512)
  runs: 3                  # N_Q (paper 10)
  mesh_resolution: 32
  part_faces: 30000        # a 32^3 part mesh (20k to 29k faces) is kept whole: decimating it to the paper's 5,000
                           # (made for its 64^3 ones) was half of predict's time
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
