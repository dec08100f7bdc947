# Shared lookups for the rules: the dataset's sequences, decided from the config alone.
from msdoas import pipeline
from msdoas.provenance import code_version
from msdoas.settings import head_seed, settings_json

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
SYNTH_ROOT = pipeline.SYNTH_ROOT
DETECTORS = config["synth"]["detectors"]
PREVIEWS = expand("results/preview/{seq}.jpg",
                  seq=[ref.name for ref in UNIQUE_SEQUENCES[: config["preview"]["sequences"]]])


wildcard_constraints:
    split="train|test|val",
    base=r"SYN-\d+",


def test_set_paths(indices):
    """The tracklet files of the test sets TS<j>, j in ``indices``."""
    return expand("results/tracklets/TS{j}.parquet", j=indices)


def evaluate_shell(model):
    """The shell of one evaluate job: ``model`` (``{input.model:q}``, a head file, or
    ``ssdoas``) on the rule's test sets, one ROC file each."""
    return (f"python -m msdoas evaluate --threads {{threads}} --model {model}"
            " --tracklets {input.tracklets:q} --features {input.features:q} --out {output:q}"
            " 2> {log:q}")
