# Tiny settings for the test suite: small images, few samples, few points.
name: test
seed: 0
splits:
  trainval: {scenes: 2}
  test: {scenes: 1}
workers: 1
assets:
  source: procedural
  procedural: {per_category: 3, seed: 0}
camera:
  per_scene: 2
  width: 160
  height: 90
render:
  samples: 2
  denoise: false
  max_bounces: 2
lighting:
  pool: {trainval: 3, test: 2}
  resolution: [32, 64]
visibility:
  min_pixels: 10
shape:
  resolution: 48
  occupancy_points: 4000
  faces_per_instance: 2000
