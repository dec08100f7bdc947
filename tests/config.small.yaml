# A small configuration for workflow tests: the same rules, a tiny synthetic world.
seed: 3
synth:
  train_sequences: 2
  test_sequences: 1
  frames: [30, 40]
  people: [6, 8]
  image_size: [320, 180]
  small_image_size: [320, 240]
  moving_camera_per_split: 1
  lookalike_fraction: 0.2
  reentry_fraction: 0.15
  group_fraction: 0.25
  noise_sigma: 4.0
  jpeg_quality: 88
  detectors: [DPM, FRCNN, SDP]
preview:
  sequences: 1
  frames: 2
