$schema: "https://json-schema.org/draft/2020-12/schema"
title: msdoas pipeline configuration
description: >
  Every key of config.yaml. Unknown keys are rejected (additionalProperties false) so that a
  typo fails before any job starts instead of being silently ignored.
type: object
additionalProperties: false
required: [seed, device, dataset, synth, preview, crops, split, embedding, tracklets, head,
           evaluation, tracker]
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
      protocol:
        description: >
          identity: track and score the test folder's sequences (they have gt: the synthetic
          default); half: learn from the first half of each train sequence's frames and track
          and score the second ("MOT17 val-half", as ByteTrack, OC-SORT and BoT-SORT report);
          auto (default): half for a real root none of whose non-train sequences has gt.
        enum: [auto, identity, half]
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
      val_sequences: {description: "Sequences in val/, numbered after test/: people no model learns from, tracked only to choose the tracker's settings (the tune target); config.yaml has 6.", type: integer, minimum: 0, maximum: 99}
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
  crops:
    description: Person crops from gt boxes (64x128 RGB).
    type: object
    additionalProperties: false
    required: [classes, min_visibility]
    properties:
      classes:
        description: gt classes cut; pedestrians (1) need consider != 0, other classes (e.g. 7) are taken whatever their flag.
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 1, maximum: 13}
      min_visibility:
        description: gt rows with visibility below this are not cut.
        type: number
        minimum: 0
        maximum: 1
  split:
    description: The identity split (train / val / test), made once from the seed.
    type: object
    additionalProperties: false
    required: [val_fraction, test_fraction]
    properties:
      val_fraction:
        description: Share of train-folder identities held out for validation.
        type: number
        minimum: 0
        maximum: 0.9
      test_fraction:
        description: Share of train-folder identities used for test when no test-folder sequence has gt.
        type: number
        minimum: 0
        maximum: 0.9
  embedding:
    description: The VGG11-based embedding and its Siamese training.
    type: object
    additionalProperties: false
    required: [width, fc, batch_norm, epochs, anchors_per_epoch, batch_size, lr, weight_decay,
               max_frame_gap, margins, negatives, augment, val_pairs, bf16, compile,
               inference_batch]
    properties:
      width: {description: "Conv channel multiplier (1.0 = paper, 64..512 channels).", type: number, exclusiveMinimum: 0, maximum: 4}
      fc: {description: "FC-6/FC-7 size (paper 4096); FC-8 gives 1000.", type: integer, minimum: 8, maximum: 16384}
      batch_norm: {description: BatchNorm after each conv (VGG11-BN)., type: boolean}
      epochs: {description: Training epochs; the best on val is kept., type: integer, minimum: 1, maximum: 1000}
      anchors_per_epoch: {description: Anchors per epoch (each gives one positive and one negative pair)., type: integer, minimum: 1}
      batch_size: {description: Anchors per optimisation step., type: integer, minimum: 2, maximum: 4096}
      lr: {description: Adam learning rate (cosine decay)., type: number, exclusiveMinimum: 0, maximum: 1}
      weight_decay: {description: L2 weight decay., type: number, minimum: 0, maximum: 1}
      max_frame_gap: {description: Frames at most between a positive and its anchor., type: integer, minimum: 1, maximum: 1000}
      margins:
        description: "N2M loss margins [positive, negative] on tanh(d/2), 0 <= m+ < m- <= 1."
        type: array
        minItems: 2
        maxItems: 2
        items: {type: number, minimum: 0, maximum: 1}
      negatives: {description: "The negative each crop of a step pays the N2M loss for: batch_hard, the closest crop of another identity among the step's crops (every same-identity pair of the step paying as a positive); sampled, its anchor's random negative (one positive and one negative pair per anchor, the paper's).", enum: [batch_hard, sampled]}
      augment: {description: Random flips and photometric jitter in training., type: boolean}
      val_pairs: {description: Balanced val pairs scored each epoch., type: integer, minimum: 2}
      bf16: {description: "bf16 autocast for training and feature extraction: auto (where the CPU/GPU has it natively), true, false; weights, FC head and loss stay fp32.", enum: [auto, true, false]}
      compile: {description: "torch.compile the conv part for feature extraction (frozen weights, BatchNorm folded, kernels fused for the CPU's AMX/AVX512 or the GPU): auto (where a C++ compiler, or Triton on CUDA, is there and a job's forward work reaches 10 TFLOP, so compiling pays: paper-size nets from ~4,000 crops, never the default net), true, false. Seconds of compilation per job; features differ from eager ones in rounding only (with bf16 the FC head is bf16 too, ~0.4%).", enum: [auto, true, false]}
      inference_batch: {description: Crops per inference batch., type: integer, minimum: 1, maximum: 65536}
  tracklets:
    description: The feature-tracklet sets of formulations I-V.
    type: object
    additionalProperties: false
    required: [T, F, S, N, sizes, same_frame_intruders, x0_from_intruder]
    properties:
      T: {description: Agent history length (LSTM memory); tracklets have T+1 elements., type: integer, minimum: 1, maximum: 200}
      F: {description: Largest frame step between consecutive elements (II, III, V)., type: integer, minimum: 1, maximum: 1000}
      S: {description: Most time steps per tracklet in III and V., type: integer, minimum: 1, maximum: 200}
      N: {description: "Most intruders per tracklet in IV and V; N < T/2 keeps the agent the mode.", type: integer, minimum: 1, maximum: 99}
      sizes:
        description: Tracklets per set for each split.
        type: object
        additionalProperties: false
        required: [train, val, test]
        properties:
          train: {description: Size of TR1..TR5., type: integer, minimum: 2}
          val: {description: Size of VAL1..VAL5., type: integer, minimum: 2}
          test: {description: Size of TS1..TS5., type: integer, minimum: 2}
      same_frame_intruders: {description: Share of intruders taken from the replaced crop's frame., type: number, minimum: 0, maximum: 1}
      x0_from_intruder: {description: Share of IV/V negatives whose x0 has an intruder's identity., type: number, minimum: 0, maximum: 1}
  head:
    description: The MS-DoAS head (LSTM + contrast layer) and its training (Algorithm 1).
    type: object
    additionalProperties: false
    required: [hidden, contrast, contrast_hidden, evidence_hidden, coherence_hidden, optimizer, epochs, batch_size, lr, weight_decay, seed]
    properties: &head_properties
      hidden: {description: LSTM hidden size (the agent feature F(a))., type: integer, minimum: 1, maximum: 4096}
      contrast: {description: "distance_sets (default: the evidence and coherence branches over the history's distances, no LSTM), coherence (distance_sets plus the LSTM and interaction branches), evidence (interaction plus the per-element single-shot distances), interaction (the paper's LSTM with F(d) and F(a) compared), concat (the literal, separable layer) or distances (the evidence branch alone).", enum: [distance_sets, coherence, evidence, interaction, concat, distances]}
      contrast_hidden: {description: Hidden units of the interaction contrast layer., type: integer, minimum: 1, maximum: 4096}
      evidence_hidden: {description: Hidden units of the evidence layer (the evidence contrast and the distance-set baseline)., type: integer, minimum: 1, maximum: 4096}
      coherence_hidden: {description: Hidden units of the coherence branch (per element and after pooling)., type: integer, minimum: 1, maximum: 4096}
      optimizer: {description: "Algorithm 1's optimiser: adam (default) or adagrad (the paper's).", enum: [adam, adagrad]}
      epochs: {description: Training epochs; the best on VALi is kept., type: integer, minimum: 1, maximum: 1000}
      batch_size: {description: Tracklets per mini-batch., type: integer, minimum: 1, maximum: 65536}
      lr: {description: Learning rate of the optimiser., type: number, exclusiveMinimum: 0, maximum: 10}
      weight_decay: {description: L2 weight decay (paper 5e-4 with Adagrad)., type: number, minimum: 0, maximum: 1}
      bf16: {description: "bf16 autocast of the forward pass in training: auto (where the CPU has it natively), true, false; weights, optimiser and loss stay fp32.", enum: [auto, true, false]}
      seed: {description: "Which training run of the heads: run s trains head TRi from seed + i + 1000 s, so 0 (the default) is seed + i; seed_spread trains TR4 and TR5 as the runs evaluation.spread_seeds. Changing it retrains the heads and what reads them, nothing upstream.", type: integer, minimum: 0, maximum: 1000000}
      per_set:
        description: "Settings of single heads that differ from the ones above, e.g. {TR3: {lr: 0.1}}; changing one (a seed too: another run of that head alone) reruns only that head, its evaluation job, the tables (and tracking if it is tracker.head)."
        type: object
        additionalProperties: false
        patternProperties:
          "^TR[1-5]$":
            description: Overrides for the head trained on this TR set.
            type: object
            additionalProperties: false
            properties: *head_properties
  evaluation:
    type: object
    additionalProperties: false
    required: [ablation_train_set, ablation_epochs, baseline_train_set, lstm_train_sets, paper_train_sets, spread_seeds]
    properties:
      ablation_train_set: {description: "Training set of the literal concat head, or null: none trained.", enum: [TR1, TR2, TR3, TR4, TR5, null]}
      ablation_epochs: {description: "Epochs of the literal concat head (in place of head.epochs): its separable layer stays at chance however long it trains.", type: integer, minimum: 1, maximum: 1000}
      baseline_train_set: {description: "Training set of the distance-set baseline (an MLP on the sorted single-shot distances of x0 to x1..xT, no LSTM).", enum: [TR1, TR2, TR3, TR4, TR5]}
      lstm_train_sets: {description: "Training sets of the default head plus the LSTM and interaction branches (the ablation that decides whether the default keeps an LSTM).", type: array, items: {enum: [TR1, TR2, TR3, TR4, TR5]}, uniqueItems: true}
      paper_train_sets: {description: "Training sets of the paper's architecture (LSTM + interaction contrast) trained with Adagrad, lr 0.05, weight decay 5e-4.", type: array, items: {enum: [TR1, TR2, TR3, TR4, TR5]}, uniqueItems: true}
      spread_seeds:
        description: "head.seed runs of the seed_spread target (not part of all): TR4 and TR5 are trained once per run, and their max accuracy on TS4 and TS5 is given as mean and sd."
        type: array
        minItems: 2
        uniqueItems: true
        items: {type: integer, minimum: 0, maximum: 1000000}
  tracker:
    description: The online tracker and its variants.
    type: object
    additionalProperties: false
    required: [head, variants, splits, real_sequences, detector_scores, appearance_weight,
               max_cost, min_iou, iou_threshold, min_hits, max_age, gating, overlay_frames]
    properties:
      head: {description: The MS-DoAS head of the msdoas variant., enum: [TR1, TR2, TR3, TR4, TR5]}
      variants:
        description: Tracker variants run under the same loop.
        type: array
        minItems: 1
        uniqueItems: true
        items: {}  # enum: the variants of msdoas.tracking.appearance (load_schema fills it in)
      splits:
        description: Dataset folders whose sequences are tracked.
        type: array
        minItems: 1
        items: {type: string}
      real_sequences:
        description: Extra MOTChallenge sequence folders to track and score.
        type: array
        items: {type: string}
      detector_scores:
        description: "[low, high] score thresholds per detector (and default)."
        type: object
        additionalProperties:
          description: "[low, high] thresholds of one detector (DPM, FRCNN, SDP or default)."
          type: array
          minItems: 2
          maxItems: 2
          items: {type: number}
        required: [default]
      appearance_weight: {description: Weight of the appearance term in the first-stage cost., type: number, minimum: 0, maximum: 1}
      max_cost: {description: Largest first-stage cost of a match., type: number, minimum: 0, maximum: 1}
      min_iou: {description: Smallest IoU of a first-stage match., type: number, minimum: 0, maximum: 1}
      iou_threshold: {description: Smallest IoU of a second-stage match., type: number, minimum: 0, maximum: 1}
      min_hits: {description: Consecutive matches before a track is reported., type: integer, minimum: 1}
      confirm_first_frame: {description: "Report the tracks born on the first frame tracked at once, without waiting min_hits matches (as ByteTrack and BoT-SORT); default false.", type: boolean}
      max_age: {description: Frames a lost track is kept., type: integer, minimum: 0}
      tentative_iou: {description: "Smallest IoU of a tentative (not yet confirmed) track's match, among the high-score detections the confirmed tracks left; default 0.3.", type: number, minimum: 0, maximum: 1}
      gating: {description: Kalman chi-square gating of first-stage pairs., type: boolean}
      report_box: {description: "What a matched track reports: its matched detection's box (detection), or the Kalman-corrected box (kalman); default detection.", enum: [detection, kalman]}
      coast_frames: {description: "Frames a lost confirmed track is still reported, at its Kalman prediction (0: only tracks matched in the frame).", type: integer, minimum: 0}
      coast_min_hits: {description: "Matches a lost track must have had over its life to be coasted (0: every confirmed track); default 0.", type: integer, minimum: 0}
      coast_min_precision: {description: "Coast only while at least this share of the sequence's coasted frames so far were bridged (the track was matched again within coast_frames); 0: always, 0.5: where a coasted box is at least as often right as wrong.", type: number, minimum: 0, maximum: 1}
      coast_at_border: {description: "Coast a lost track whose prediction reaches the image's left or right side too (false: a track there has mostly left the view; default false).", type: boolean}
      appearance_scale: {description: "How a DoAS is read (appearance variants): negatives, rescaled per sequence so that the median single-shot DoAS of two detections of one frame (different people) reads as the N2M negative margin 0.3, online and without labels (an embedding learnt elsewhere compresses a new domain); none, as the embedding gives it.", enum: [negatives, none]}
      reid: {description: "Re-identify lost tracks by appearance alone, outside the Kalman gate (appearance variants); default true.", type: boolean}
      reid_similarity: {description: "Smallest DoAS of a re-identification; default 0.9.", type: number, minimum: 0, maximum: 1}
      reid_radius: {description: "Largest distance of a re-identified detection's centre from a lost track's prediction, in track heights; default 2.", type: number, exclusiveMinimum: 0}
      variant_settings:
        description: "Per-variant values of the association keys over the ones above (the tune target writes its winners as this, results/tuning/best.yaml)."
        type: object
        additionalProperties: false
        # properties: one per variant, each the association keys above (load_schema fills them in)
      bf16: {description: "The MS-DoAS head's LSTM over all tracks in bf16: auto (where the CPU has it natively), true, false.", enum: [auto, true, false]}
      overlay_frames: {description: Frames of the overlay video., type: integer, minimum: 1}
      use_tuned:
        description: "Track with the tune target's winners (results/tuning/<variant>.csv, chosen on the validation sequences: under the half protocol the learning halves) over the configured values of the tuning.grid keys. auto: for a real root under the half protocol; true: always; false: never (track with the configured values)."
        enum: [auto, true, false]
  interpolation:
    description: "Offline variants: an online variant's track files with their short gaps filled (ByteTrack's and BoT-SORT's post-process), written as results/tracking/<variant>-interpolated/ and scored beside the online variants. Optional: without it, none."
    type: object
    additionalProperties: false
    properties:
      variants:
        description: "Online variants to interpolate, those of them in tracker.variants (so tracking only motion, say, needs no edit here); [] for none."
        type: array
        uniqueItems: true
        items: {}  # enum: the tracker's variants (load_schema fills it in)
      max_gap: {description: "A track's gaps of up to this many missing frames are filled with boxes linear between the two ends (ByteTrack: 20); 0 fills none.", type: integer, minimum: 0, maximum: 10000}
  tuning:
    description: "The tune target: tracker settings tried on the validation sequences (results/tuning/)."
    type: object
    additionalProperties: false
    properties:
      grid:
        description: "Values to try per association key (any key of tracker.variant_settings), one key at a time from the configured settings."
        type: object
      rounds: {description: "Coordinate-descent passes over the grid (a pass that changes nothing ends it).", type: integer, minimum: 1, maximum: 10}
      min_gain: {description: "HOTA gain (a fraction: 0.001 is 0.1 points) a changed value must beat on the validation sequences to be kept; smaller gains are their noise. 0: any gain, IDF1 breaking ties.", type: number, minimum: 0, maximum: 0.1}
      transfer_variants:
        description: "Variants of the transfer target (not in all): each grid value changed alone from the variant's configured settings, scored on the validation sequences and on tracker.real_sequences (results/tuning/transfer.csv)."
        type: array
        items: {}  # enum: the tracker's variants (load_schema fills it in)
        minItems: 1
        uniqueItems: true
