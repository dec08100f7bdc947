# msdoas configuration. Every key is documented and validated by
# workflow/schemas/config.schema.yaml: an unknown key, a wrong type or a value out of range
# stops the run before any job starts. Override on the command line, e.g.
#   snakemake --cores 2 all --config seed=3
seed: 17                 # every random step derives from this seed
device: auto             # auto | cpu | cuda for the learning stages

dataset:
  root: null             # null: the synthetic default, generated under results/data/SYN17.
                         # Or a MOTChallenge root, e.g. /data/MOT17 (train/MOT17-02-FRCNN/...).
  splits: [train, test]  # split folders read under the root
  protocol: auto         # identity: track the test folder (with gt: the synthetic default);
                         # half: learn from the first half of each train sequence, track
                         # the second ("MOT17 val-half"); auto: half for a real root whose
                         # test sequences have no gt (MOT17/MOT20/MOT15 as downloaded)

synth:                   # the synthetic MOT17-like default (only when dataset.root is null)
  train_sequences: 7     # SYN-01..SYN-07 in train/
  test_sequences: 7      # SYN-08..SYN-14 in test/ (with gt, unlike MOT17's test split)
  val_sequences: 6       # SYN-15..SYN-20 in val/: the tracker's validation sequences (people
                         # no model learns from), tracked only by the tune target
  frames: [200, 300]     # each sequence draws its length in this range
  people: [14, 22]       # pedestrians in the scene at once, drawn per sequence
  image_size: [960, 540]        # width, height
  small_image_size: [640, 480]  # the third sequence of each split
  moving_camera_per_split: 1    # the first sequence of each split pans (14 fps)
  lookalike_fraction: 0.2       # identities that copy another up to one small detail
  reentry_fraction: 0.15        # pedestrians who leave and come back with the same identity
  group_fraction: 0.25          # arrivals in groups of 2-4 (crowds)
  noise_sigma: 4.0              # sensor noise, grey levels
  jpeg_quality: 88
  detectors: [DPM, FRCNN, SDP]  # one copy of each sequence per public detector

preview:
  sequences: 2           # preview sheets for the first sequences, results/preview/<SEQ>.jpg
  frames: 4              # frames per sheet

crops:                   # person crops from gt boxes, 64x128 RGB (results/crops/<SEQ>.parquet)
  classes: [1]           # gt classes cut: 1 pedestrian (consider != 0); add 7 for static persons
  min_visibility: 0.3    # drop gt rows less visible than this (a float comparison)

split:                   # one identity split for every later step (results/splits/identities.parquet)
  val_fraction: 0.15     # share of train-folder identities held out for validation
  test_fraction: 0.25    # share of train-folder identities used as test, only when no
                         # test-folder sequence has gt (real MOT17); else test = test folder

embedding:               # the VGG11-based Siamese embedding (results/embedding/, results/features/)
  width: 0.125           # conv channel multiplier: 1.0 is the paper's 64..512 (8..64 here)
  fc: 256                # FC-6/FC-7 size: 4096 in the paper; FC-8 always gives 1000
  batch_norm: true       # BatchNorm after each conv (VGG11-BN): trains from scratch reliably
  epochs: 4
  anchors_per_epoch: 4000   # anchors per epoch, each with one positive and one negative pair
  batch_size: 64            # anchors per step (3 x 64 images through the shared net)
  lr: 0.001                 # Adam, cosine decay
  weight_decay: 0.0005
  max_frame_gap: 16         # a positive partner is at most this many frames from its anchor
  margins: [0.3, 0.7]       # N2M contrastive loss margins (positive, negative)
  negatives: sampled        # each crop's negative: sampled (the anchor's random one, the paper's)
                            # or batch_hard (the closest other identity among the step's crops)
  augment: true             # random flips and brightness/contrast jitter while training
  val_pairs: 2000           # balanced val pairs scored after each epoch (model selection)
  bf16: auto                # bf16 autocast (training and features): auto (where native), true, false
  compile: auto             # torch.compile for features: auto (C++ compiler there, job >= 10 TFLOP), true, false
  inference_batch: 256

tracklets:               # feature-tracklet sets I-V (results/tracklets/{TR,VAL,TS}{1..5}.parquet)
  T: 15                  # agent history length (LSTM memory); tracklets have T+1 elements
  F: 16                  # largest frame step (the author's published setting)
  S: 3                   # most time steps per tracklet in III and V (not published; our choice)
  N: 4                   # most intruders per tracklet in IV and V (not published; < T/2)
  sizes:                 # tracklets per set, half positive, half negative
    train: 20000         # TR1..TR5
    val: 4000            # VAL1..VAL5 (model selection of the heads)
    test: 10000          # TS1..TS5
  same_frame_intruders: 0.5  # share of intruders taken from the replaced crop's own frame
  x0_from_intruder: 0.5      # share of IV/V negatives whose x0 is one of their intruders

head:                    # the MS-DoAS head, one per TR set (results/heads/TR{1..5}.pt)
  hidden: 128            # LSTM hidden size: the agent feature F(a) (heads with an LSTM)
  contrast: distance_sets  # distance_sets: the evidence and coherence branches, no LSTM;
                         # coherence: distance_sets plus the LSTM and interaction branches;
                         # evidence: interaction + the T single-shot distances of x0 to x1..xT
                         # (sorted, and x1..x3 in order) -> hidden ReLU -> 2 logits, added;
                         # interaction: the paper's LSTM with [p, F(a), |p-F(a)|, p*F(a)] ->
                         # hidden ReLU -> 2 logits, p = W F(d); concat: the paper's literal
                         # (separable) layer; distances: the evidence branch alone
                         # (docs/method.md: each branch; docs/experiments.md: the ablation)
  contrast_hidden: 64    # hidden units of the interaction contrast layer
  evidence_hidden: 32    # hidden units of the evidence layer
  coherence_hidden: 32   # hidden units of the coherence branch (per element and after pooling)
  optimizer: adam        # adam, or adagrad (the paper's; lr 0.05, weight_decay 0.0005 there)
  epochs: 12             # the epoch with the best VALi accuracy is kept
  batch_size: 128
  lr: 0.005              # of head.optimizer (Adagrad, the paper's: 0.05)
  weight_decay: 0        # L2 weight decay (the paper's: 0.0005, with Adagrad)
  bf16: auto             # bf16 autocast in training: auto (where native), true, false
  seed: 0                # run of the heads: run s trains TRi from seed + i + 1000 s
                         # (0: the default; seed_spread trains evaluation.spread_seeds)
  per_set: {}            # overrides for single heads, e.g. {TR3: {lr: 0.1, epochs: 12}}
                         # (a seed there makes another run of that head alone)

evaluation:
  ablation_train_set: null  # the literal concat head is trained on this set (e.g. TR5;
                            # null: not trained, it stays at chance)
  ablation_epochs: 2        # ... for this many epochs (in place of head.epochs)
  baseline_train_set: TR4   # the distance-set baseline (MLP on sorted distances) on this set
  lstm_train_sets: []       # the default head plus the LSTM and interaction branches, the
                            # ablation that took them out (e.g. [TR4, TR5])
  paper_train_sets: [TR4]   # the paper's architecture (LSTM + interaction contrast), trained
                            # as the paper trains it (Adagrad, lr 0.05, weight decay 5e-4)
  spread_seeds: [1, 2, 3]   # head.seed runs of `snakemake --cores 2 seed_spread` (not in all):
                            # TR4 and TR5 trained once per run, mean +- sd on TS4 and TS5

tracker:                 # online tracking-by-detection (results/tracking/<variant>/<SEQ>.txt)
  head: TR5              # the MS-DoAS head the msdoas variant uses
  variants: [msdoas, ssdoas, motion]  # msdoas, single-shot appearance, motion only
  splits: [test]         # dataset folders whose sequences (every detector copy) are tracked
  real_sequences: []     # more MOTChallenge sequence folders to track and score, e.g.
                         # [../shared/data/real/TUD-Campus]
  detector_scores:       # [low, high] detection-score thresholds (DPM scores are margins)
    DPM: [-1.0, 0.3]
    FRCNN: [0.1, 0.5]
    SDP: [0.1, 0.5]
    default: [0.1, 0.5]  # sequences without a detector suffix
  appearance_weight: 0.6 # cost = w (1 - DoAS) + (1 - w) (1 - IoU), first stage
  max_cost: 0.7          # a first-stage match needs cost <= max_cost
  min_iou: 0.1           # and IoU >= min_iou (plus the Kalman gate)
  iou_threshold: 0.5     # second stage (low-score detections): IoU only
  min_hits: 3            # consecutive matches before a track is reported
  confirm_first_frame: false  # true: the tracks born on the first frame tracked are reported
                         # at once (as ByteTrack, BoT-SORT; step 6 of Tracker.step)
  tentative_iou: 0.3     # tracks not yet confirmed match the detections the confirmed ones
                         # left, by IoU >= tentative_iou (as BoT-SORT's unconfirmed stage)
  max_age: 30            # frames a lost track is kept
  gating: true           # forbid pairs outside the Kalman chi-square 95% gate
  report_box: detection  # a matched track reports its detection's box (or kalman: the
                         # corrected Kalman box, which lags low-IoU matches)
  coast_frames: 5        # a lost track is still reported, at its Kalman prediction, for
                         # this many frames (0: only matched tracks are reported)
  coast_min_hits: 0      # ... if it was matched at least this often (0: every confirmed
                         # track; tune tries 5 and 10: a real detector's short false tracks)
  coast_min_precision: 0.5  # ... while at least this share of the sequence's coasted frames
                         # so far were bridged (matched again within coast_frames): an
                         # estimate of the coasted boxes' precision; 0: always coast
                         # (step 8 of Tracker.step)
  coast_at_border: false # ... also where the prediction reaches the image's left or right
                         # side (false: a lost track there has mostly left the view)
  appearance_scale: negatives  # negatives: each sequence's DoAS rescaled so that two
                         # detections of one frame (different people) read as the N2M
                         # negative margin, online, no labels; none: the embedding's DoAS
  reid: true             # re-identify lost tracks by appearance alone, outside the gate
  reid_similarity: 0.9   # ... where DoAS >= reid_similarity
  reid_radius: 2.0       # ... and the centre is within reid_radius track heights
  variant_settings:      # per-variant values of the keys above: the tune target's winners
                         # (results/tuning/best.yaml, chosen on the val/ sequences from the
                         # values above). Precedence: a shared key above that --config or
                         # --configfile changes applies to every variant, over these; a
                         # variant's own value changed there wins for that variant
    msdoas: {appearance_weight: 0.4, coast_frames: 8, coast_min_hits: 0,
             coast_min_precision: 0.0, gating: false, max_age: 30, max_cost: 0.7,
             min_hits: 2, reid_similarity: 0.9, tentative_iou: 0.5}
    ssdoas: {appearance_weight: 0.5, coast_frames: 8, coast_min_hits: 0,
             coast_min_precision: 0.0, gating: true, max_age: 30, max_cost: 0.7,
             min_hits: 2, reid_similarity: 0.9, tentative_iou: 0.5}
    motion: {coast_frames: 8, coast_min_hits: 0, coast_min_precision: 0.0, gating: false,
             max_age: 30, max_cost: 0.7, min_hits: 2, tentative_iou: 0.5}
  bf16: auto             # the head's LSTM over the tracks in bf16: auto (where native), true, false
  overlay_frames: 150    # frames of the rendered overlay video (results/figures/)
  use_tuned: auto        # track with the tune target's winners (results/tuning/<variant>.csv)
                         # over the configured values of the tuning.grid keys; auto: for a
                         # real root under the half protocol (chosen on its learning halves);
                         # true: always; false: the configured values

interpolation:           # offline variants (optional section): an online variant's track files
                         # with their short gaps filled, as ByteTrack's and BoT-SORT's offline
                         # numbers (results/tracking/<variant>-interpolated/, scored beside the
                         # online variants; it needs the future, so it is never the online result)
  variants: [msdoas]     # online variants to interpolate, where tracker.variants has them; []: none
  max_gap: 30            # gaps of up to this many missing frames filled linearly (ByteTrack: 20;
                         # chosen on val/)

tuning:                  # snakemake --cores 2 tune: settings tried on the validation
                         # sequences (synth val/), one key at a time (results/tuning/)
  grid:
    appearance_weight: [0.3, 0.4, 0.5, 0.6, 0.7]
    max_cost: [0.6, 0.7, 0.8, 0.9]
    min_hits: [2, 3]
    max_age: [30, 60]
    coast_frames: [0, 2, 5, 8]
    coast_min_hits: [0, 5, 10]
    coast_min_precision: [0.5, 0.4, 0.3, 0.0]
    tentative_iou: [0.3, 0.5]
    gating: [true, false]
    reid_similarity: [0.8, 0.9, 0.95]
  rounds: 2
  min_gain: 0.0          # a changed value is kept only where it raises HOTA by more than this
                         # (a fraction; 0: any gain, IDF1 breaking exact ties)
  transfer_variants: [msdoas]  # snakemake --cores 2 transfer (not in all): each grid value
                         # changed alone from the variant's settings, scored on val/ and on
                         # tracker.real_sequences; the Spearman correlation of the two HOTA
                         # deltas says whether settings chosen on val/ transfer
