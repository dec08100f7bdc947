# A small configuration for workflow tests: the same rules, a tiny synthetic world.
seed: 3
synth:
  train_sequences: 2
  test_sequences: 1
  val_sequences: 1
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
crops:
  classes: [1]
  min_visibility: 0.3
split:
  val_fraction: 0.2
  test_fraction: 0.25
embedding:
  width: 0.0625
  fc: 64
  batch_norm: true
  epochs: 1
  anchors_per_epoch: 128
  batch_size: 32
  lr: 0.003
  weight_decay: 0.0005
  max_frame_gap: 16
  margins: [0.3, 0.7]
  negatives: sampled
  augment: true
  val_pairs: 64
  bf16: false            # fp32 everywhere: the reliability tests compare two runs byte for
                          # byte in the mode every CPU has
  compile: false          # tests/test_embedding.py checks the compiled path once
  inference_batch: 256
tracklets:
  T: 8
  F: 8
  S: 2
  N: 3
  sizes: {train: 400, val: 100, test: 200}
  same_frame_intruders: 0.5
  x0_from_intruder: 0.5
head:
  hidden: 16
  contrast: distance_sets
  contrast_hidden: 16
  evidence_hidden: 8
  epochs: 1
  batch_size: 64
  lr: 0.05
  weight_decay: 0.0005
  bf16: false
evaluation:
  ablation_train_set: TR5
  ablation_epochs: 1
  baseline_train_set: TR4
  lstm_train_sets: [TR4]
  paper_train_sets: [TR4]
  spread_seeds: [1, 2]
tracker:
  head: TR5
  variants: [msdoas, ssdoas, motion]
  splits: [test]
  real_sequences: []
  detector_scores:
    DPM: [-1.0, 0.3]
    FRCNN: [0.1, 0.5]
    SDP: [0.1, 0.5]
    default: [0.1, 0.5]
  appearance_weight: 0.6
  max_cost: 0.7
  min_iou: 0.1
  iou_threshold: 0.5
  min_hits: 3
  max_age: 30
  gating: true
  overlay_frames: 20
  bf16: false

tuning:
  grid:
    min_hits: [2, 3]
    coast_frames: [0, 5]
  rounds: 1
