$schema: "https://json-schema.org/draft/2020-12/schema"
title: msdoas pipeline configuration
description: >
  Every key of config.yaml. Unknown keys are rejected (additionalProperties false) so that a
  typo fails before any job starts instead of being silently ignored.
type: object
additionalProperties: false
required: [seed, device, dataset, synth, preview]
properties:
  seed:
    description: One seed for every random step; the same config and seed give the same artifacts.
    type: integer
    minimum: 0
  device:
    description: Where learning stages run. auto takes CUDA when present, else the CPU.
    enum: [auto, cpu, cuda]
  dataset:
    type: object
    additionalProperties: false
    required: [root, splits]
    properties:
      root:
        description: >
          null generates the synthetic MOT17-like default under results/data/SYN17; a path
          names a MOTChallenge root (train/ and test/ with sequence folders) used unchanged.
        type: [string, "null"]
      splits:
        description: Split folders to read under the root.
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: string, minLength: 1}
  synth:
    description: The synthetic default (used only when dataset.root is null).
    type: object
    additionalProperties: false
    required: [train_sequences, test_sequences, frames, people, image_size, small_image_size,
               moving_camera_per_split, lookalike_fraction, reentry_fraction, group_fraction,
               noise_sigma, jpeg_quality, detectors]
    properties:
      train_sequences: {description: Sequences in train/., type: integer, minimum: 1, maximum: 99}
      test_sequences: {description: Sequences in test/., type: integer, minimum: 0, maximum: 99}
      frames:
        description: "[min, max] frames per sequence (each sequence draws its length)."
        type: array
        items: {type: integer, minimum: 2, maximum: 100000}
        minItems: 2
        maxItems: 2
      people:
        description: "[min, max] pedestrians walking in the scene at once."
        type: array
        items: {type: integer, minimum: 1, maximum: 500}
        minItems: 2
        maxItems: 2
      image_size:
        description: "[width, height] of the frames, pixels."
        type: array
        items: {type: integer, minimum: 64, maximum: 4096}
        minItems: 2
        maxItems: 2
      small_image_size:
        description: "[width, height] of the third sequence of each split (as MOT17-05/06 are 640x480)."
        type: array
        items: {type: integer, minimum: 64, maximum: 4096}
        minItems: 2
        maxItems: 2
      moving_camera_per_split:
        description: 1 gives the first sequence of each split a panning camera at 14 fps; 0 none.
        type: integer
        minimum: 0
        maximum: 1
      lookalike_fraction:
        description: Share of identities that copy another one in the scene up to one small detail.
        type: number
        minimum: 0
        maximum: 1
      reentry_fraction:
        description: Share of pedestrians who come back (same identity) after leaving the view.
        type: number
        minimum: 0
        maximum: 1
      group_fraction:
        description: Share of arrivals that come as a group of 2-4 walking side by side.
        type: number
        minimum: 0
        maximum: 1
      noise_sigma:
        description: Standard deviation of the sensor noise, in grey levels.
        type: number
        minimum: 0
        maximum: 50
      jpeg_quality:
        description: JPEG quality of the written frames.
        type: integer
        minimum: 10
        maximum: 100
      detectors:
        description: Detector copies written per sequence (MOT17's public detectors).
        type: array
        minItems: 1
        uniqueItems: true
        items: {enum: [DPM, FRCNN, SDP]}
  preview:
    type: object
    additionalProperties: false
    required: [sequences, frames]
    properties:
      sequences:
        description: How many sequences (first ones, one detector copy each) get a preview sheet.
        type: integer
        minimum: 0
      frames:
        description: Frames per preview sheet, spread evenly over the sequence.
        type: integer
        minimum: 1
        maximum: 16
