# Shared lookups for the rules: the dataset's sequences, decided from the config alone, and
# the rules' input functions (they read the stage files' tables, e.g. TRACKED, when called).
import shlex

from msdoas import pipeline
from msdoas.provenance import code_version
from msdoas.settings import REFERENCE_HEADS, head_seed, reference_heads, settings_json
from msdoas.tracking.variants import needs_of, settings_variant_of

SEQUENCES = pipeline.sequences(config)
UNIQUE_SEQUENCES = pipeline.unique_sequences(config)
SEQUENCE_BY_NAME = {ref.name: ref for ref in SEQUENCES}
VALIDATION_SEQUENCES = pipeline.validation_sequences(config)  # tracked only by `tune`
DATASET_SEQUENCES = [ref for ref in SEQUENCES if ref not in VALIDATION_SEQUENCES]
LEARNING_SEQUENCES = pipeline.learning_sequences(config)  # unique, with gt
UNIQUE_BY_BASE = pipeline.by_base(LEARNING_SEQUENCES)
CROPS = expand("results/crops/{seq}.parquet", seq=list(UNIQUE_BY_BASE))
FEATURES = expand("results/features/{seq}.parquet", seq=list(UNIQUE_BY_BASE))
SYNTHETIC = pipeline.is_synthetic(config)
USE_TUNED = pipeline.uses_tuned_settings(config)  # track jobs take tune's winners
SYNTH_ROOT = pipeline.SYNTH_ROOT
DETECTORS = config["synth"]["detectors"]
# The embedding waits for every crop, and everything learnt waits for the embedding: the
# jobs before it run first, the ones that can wait (e.g. motion tracking) fill in beside it.
BEFORE_EMBEDDING_PRIORITY = 10
PREVIEWS = expand("results/preview/{seq}.jpg",
                  seq=[ref.name for ref in UNIQUE_SEQUENCES[: config["preview"]["sequences"]]])


wildcard_constraints:
    split="train|test|val",
    base=r"SYN-\d+",


def synth_copies(*parts):
    """One generated sequence's file ``parts`` in each detector copy (split, base wildcards)."""
    return expand(os.path.join(SYNTH_ROOT, "{{split}}", "{{base}}-{det}", *parts),
                  det=DETECTORS)


def synth_root_of(seqinfo):
    """The dataset root of a generated copy's seqinfo.ini (<root>/<split>/<seq>/...)."""
    return os.path.dirname(os.path.dirname(os.path.dirname(seqinfo)))


def test_set_paths(indices):
    """The tracklet files of the test sets TS<j>, j in ``indices``."""
    return expand("results/tracklets/TS{j}.parquet", j=indices)


def own_validation_set(head):
    """The VALi tracklets of a head trained on TRi (``TR4``, ``lstm-TR4``): its threshold
    for the deployable accuracy of the tables is chosen there."""
    return f"results/tracklets/VAL{head[-1]}.parquet"


def evaluate_shell(model):
    """The shell of one evaluate job: ``model`` (``{input.model:q}``, a head file, or
    ``ssdoas``) on the rule's test sets, one ROC file each."""
    return (f"python -m msdoas evaluate --threads {{threads}} --model {model}"
            " --tracklets {input.tracklets:q} --features {input.features:q} --out {output:q}"
            " 2> {log:q}")


def preview_inputs(wildcards):
    """The sequence's gt, or its detections where it has none (a MOT17 test sequence)."""
    ref = SEQUENCE_BY_NAME[wildcards.seq]
    return {"seqinfo": ref.seqinfo, "boxes": ref.gt if ref.has_gt else ref.det}


def appearance_inputs(variant, detections):
    """What ``variant`` needs (msdoas.tracking.variants): ``detections`` (the folders of
    its detection features), a head."""
    needs = needs_of(variant)
    inputs = {"detections": detections} if needs.features else {}
    if needs.head:
        inputs["head"] = TRACKING_HEAD
    return inputs


def appearance_options(input, feature_files):
    """The --detections (``feature_files``) and --head options of the inputs given."""
    options = []
    if "detections" in input.keys():
        options.append("--detections " + " ".join(shlex.quote(f) for f in feature_files))
    if "head" in input.keys():
        options.append(f"--head {shlex.quote(str(input.head))}")
    return " ".join(options)


def tracking_inputs(wildcards):
    """What the variant needs, and its tune winners where tracker.use_tuned applies."""
    inputs = appearance_inputs(wildcards.variant,
                               f"results/detections/{TRACKED[wildcards.seq].base}")
    if USE_TUNED:
        inputs["tuned"] = f"results/tuning/{settings_variant_of(wildcards.variant)}.csv"
    return inputs


def tracking_options(wildcards, input):
    ref = TRACKED[wildcards.seq]
    options = appearance_options(input, [f"results/detections/{ref.base}/{ref.name}.parquet"])
    if "tuned" in input.keys():
        options += f" --tuned {shlex.quote(str(input.tuned))}"
    return options


def tuning_inputs(wildcards):
    """The validation sequences, and what the variant needs (msdoas.tracking.variants)."""
    if not VALIDATION_SEQUENCES:
        raise ValueError("tune: no validation sequences: the synthetic default has them in "
                         "val/ (synth.val_sequences), the half protocol in the train "
                         "sequences' learning halves; this dataset has neither")
    return {"seqinfo": [ref.seqinfo for ref in VALIDATION_SEQUENCES],
            "gt": [ref.gt for ref in VALIDATION_SEQUENCES],
            **appearance_inputs(wildcards.variant, sorted(
                {f"results/detections/{ref.base}" for ref in VALIDATION_SEQUENCES}))}


def tuning_options(wildcards, input):
    return appearance_options(input, [f"results/detections/{ref.base}/{ref.name}.parquet"
                                      for ref in VALIDATION_SEQUENCES])


def transfer_inputs(wildcards):
    """tune's inputs, the real sequences' gt and their detection features."""
    if not real_tracked():
        raise ValueError("transfer: name real sequences with gt in tracker.real_sequences, "
                         "e.g. --config tracker='{real_sequences: [/data/TUD-Campus]}'")
    inputs = tuning_inputs(wildcards)
    inputs["real_gt"] = [ref.gt for ref in real_tracked()]
    if "detections" in inputs:
        inputs["detections"] = sorted({*inputs["detections"],
                                       *(f"results/detections/{r.base}" for r in real_tracked())})
    return inputs


def transfer_options(wildcards, input):
    options = tuning_options(wildcards, input)
    if "detections" in input.keys():
        options += " --real-detections " + " ".join(
            shlex.quote(f"results/detections/{ref.base}/{ref.name}.parquet")
            for ref in real_tracked())
    return options


def real_tracked():
    """The tracked real sequences (tracker.real_sequences): the transfer check's."""
    return [ref for ref in TRACKED.values() if ref.split == "real"]
