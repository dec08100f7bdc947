# msdoas: Deep Multi-Shot DoAS pipeline. Thin on purpose: configuration, validation, the
# stage rules (workflow/rules/*.smk) and the final target. All logic lives in msdoas/.
import os

from msdoas.config import DEFAULT_CONFIG, validate_config

configfile: DEFAULT_CONFIG
validate_config(config, base=DEFAULT_CONFIG)  # a changed shared tracker value acts everywhere

report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/data.smk"
include: "workflow/rules/crops.smk"
include: "workflow/rules/embedding.smk"
include: "workflow/rules/tracklets.smk"
include: "workflow/rules/heads.smk"
include: "workflow/rules/evaluation.smk"
include: "workflow/rules/tracking.smk"
include: "workflow/rules/scoring.smk"
include: "workflow/rules/tuning.smk"
include: "workflow/rules/benchmarks.smk"


rule all:
    input:
        PIPELINE_TARGETS,
        rules.benchmark_table.output,
    default_target: True


onsuccess:
    if USE_TUNED:
        print("msdoas: tracked with the settings tune chose on the validation sequences "
              "(results/tuning/tracker.md); tracker.use_tuned=false tracks with config.yaml's")
