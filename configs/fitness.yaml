# The consumer-fitness experiment (make fitness, docs/FITNESS.md): procedural models of all ten
# categories, trainval and test from disjoint models, textures and HDR maps (as every config),
# rendered cheaply enough for two CPU cores.
#
# Why these settings do not change what the model sees: refmodel lifts data.points = 2,048
# points (cpu-small) from the frame's depth and colour. At 320 x 180 a frame still has about
# 50,000 valid pixels, 25 times the points drawn, at the paper's field of view (86.64 deg),
# so the cloud covers the same surfaces with the same density of draws; the colour of each
# point is a feature, rendered at 4 samples and denoised (the field notes measured 35.2 dB against
# a converged reference at 4 samples with the denoiser, 37.3 dB at 8: noise the colour jitter of
# training exceeds). Ten cameras a scene
# (the paper's number) share one scene build, room and shape export between ten frames.
# Cost here: about 2 s a frame on 2 cores (Cycles 2.0 s), and a few minutes for the part shapes.
name: fitness
seed: 0
splits:
  trainval: {scenes: 54, train_frames: 480}   # 540 frames: 480 in train.txt (the experiment's 1x / 4x / 16x are
                           # the first 30 / 120 / 480 of its stratified order), 60 in val.txt: seen models, unseen views
  test: {scenes: 30, cameras: 2}   # 60 frames of models, textures and HDR maps that trainval never uses, all 20
                           # test models in about 80 placements; before 2026-12-25 {scenes: 6} of 10 cameras showed 12
                           # of them in 18, and AP@50's sampling error over scenes was twice this split's (FITNESS.md)
workers: 1
maps: []                   # the reference model reads none of them (and a run before they were a default reads so)
assets:
  source: procedural
  procedural: {per_category: 10, seed: 0}   # 8 trainval and 2 test models per category
scene:
  cover: categories        # every category leads a scene in turn
camera:
  per_scene: 10
  width: 320
  height: 180
render:
  samples: 4
  denoise: true
  denoise_prefilter_quality: fast   # as default.yaml: the render stage denoises with OIDN's fast guide network
  indirect_detail: false
shape:
  resolution: 96
  occupancy_points: 20000  # the model draws 128 a part a step
lighting:
  pool: {trainval: 12, test: 4}
