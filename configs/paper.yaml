# The paper's dataset (NeurIPS 2023, "Dataset Details" appendix; SPEC.md).
# Needs a local PartNet-Mobility copy: DATAGEN_PARTNET_DIR=/path/to/partnet-mobility
# (or assets.partnet_dir=...). Models are split 8:2 by model id per category; the
# paper's counts are trainval/test: dishwasher 33/9, trashcan 47/11, safe 24/6,
# oven 14/4, storage 266/68, table 60/16, microwave 10/3, refrigerator 33/9,
# washing_machine 13/4, box 20/6.
name: paper
seed: 0
splits:
  # 188,726 trainval frames and 4,000 test frames at up to 10 cameras per scene.
  trainval: {scenes: 18873, train_frames: 20000}   # 20,000 frames train (train.txt), the rest validate
  test: {scenes: 400}
workers: 2
assets:
  source: partnet
  partnet_dir: null            # from DATAGEN_PARTNET_DIR
  test_fraction: 0.2           # ~8:2 split by CAD model, no overlap
  reference: assets_manifest/partnet_mobility.json   # every user gets the same split of the public ids
  categories: [dishwasher, trashcan, safe, oven, storage, table, microwave, refrigerator, washing_machine, box]
  freeze:                      # joints below an articulated part are always frozen
    labels: [knob, button, wheel, rotation_tray, translation_tray, caster, shelf]   # shelf: dishwasher racks
    continuous: true
    min_size: 0.0
augment:
  flip_probability: 0.5        # random horizontal flip
  resize: proportional         # anisotropic resize: overall size from the category range, side ratios within proportion
  proportion: [0.8, 1.25]      # each side ratio of the model changes by at most this factor
  revolute_max_deg: 135.0      # revolute d_max unless the part would touch the floor first
  floor_clearance: 0.0
scene:
  instances: [1, 4]            # 1-4 categories sampled uniformly with replacement
  yaw_deg: 90.0                # yaw within +-90 deg, facing the camera side
  gap: [0.1, 0.8]              # metres to the nearest other instance
camera:
  per_scene: 10                # up to 10 camera poses per scene
  width: 640
  height: 360
  hfov_deg: 86.64
  sector_deg: 80.0             # circular sector spanning +-80 deg around the front
  min_distance: 0.5            # metres from every instance
  distance: [1.0, 3.5]
  height_range: [0.6, 2.2]
visibility:
  max_occlusion: 0.5           # ignored if more than 50% of the silhouette is occluded
  max_truncation: 0.25         # ... or more than 25% truncated by the image border
  scale: 0.5
render:
  samples: 40                  # the render quality benchmark's pick for PartNet-Mobility frames (docs/RENDER.md),
  sampling_pattern: blue_noise # with Cycles' blue-noise sequence (the render default)
  denoise: true
  device: auto                 # a GPU when Cycles finds one
  indirect_detail: false       # bump and fine noise octaves for camera rays only: the same quality, 11% less time
  # the other render keys (denoiser variants, bounces per ray type, world map, ...) keep the
  # defaults the render quality benchmark measured (docs/RENDER.md)
materials:
  randomize_splits: [trainval] # test keeps the models' original materials
  room_pool: {trainval: 353, test: 85}
  part_pool: 2923
lighting:
  pool: {trainval: 113, test: 29}
  resolution: [512, 1024]
shape:
  method: auto
  resolution: 128
  faces_per_instance: 10000    # quadric decimation to ~10k faces per instance
  occupancy_points: 100000
  surface_sigmas: [0.1, 0.01]
