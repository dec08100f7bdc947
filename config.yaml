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

synth:                   # the synthetic MOT17-like default (only when dataset.root is null)
  train_sequences: 7     # SYN-01..SYN-07 in train/
  test_sequences: 7      # SYN-08..SYN-14 in test/ (with gt, unlike MOT17's test split)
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
