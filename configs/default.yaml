# The default dataset: embedded procedural assets of all ten categories, paper camera
# (640x360, 86.64 deg), a few scenes per split. 4 to 12 minutes on 2 cores (README).
name: default
seed: 0
splits:
  trainval: {scenes: 7, train_frames: 15}   # train.txt: 15 of the 21 trainval frames; val.txt the rest
  test: {scenes: 3}
workers: 1
assets:
  source: procedural
  procedural: {per_category: 10, seed: 0}
scene:
  cover: categories        # 10 scenes: every category leads one of them
camera:
  per_scene: 3
render:
  samples: 7                  # the render quality benchmark's pick for procedural frames (docs/RENDER.md),
  sampling_pattern: blue_noise # with Cycles' blue-noise sequence (the render default)
  denoise: true
  denoise_prefilter_quality: fast # the guides cleaned by OpenImageDenoise's fast network (the render stage
                               # denoises; Cycles would use the high one): 7 samples this way beat 6 in less time
  indirect_detail: false       # bump and fine noise octaves for camera rays only: the same quality, 6-14% less time
lighting:
  pool: {trainval: 12, test: 4}
