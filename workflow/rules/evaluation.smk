# Stage 6, evaluation: every head TRi on every test set TSj (the 5x5 matrix), the
# single-shot baseline and the literal head on each TSj; tables and ROC figures.

TRAINED_HEADS = [f"TR{i}" for i in range(1, 6)] + reference_heads(config)
MATRIX_ROCS = expand("results/roc/TR{i}_TS{j}.csv", i=range(1, 6), j=range(1, 6))
EXTRA_ROCS = expand("results/roc/ssdoas_TS{j}.csv", j=range(1, 6)) + expand(
    "results/roc/{head}_TS{j}.csv", head=reference_heads(config), j=range(1, 6))
VALIDATION_ROCS = expand("results/roc/{head}_VAL.csv", head=TRAINED_HEADS)
ROC_FIGURES = expand("results/figures/roc_TR{i}.png", i=range(1, 6)) + expand(
    "results/figures/roc_TS{j}.png", j=range(1, 6))


wildcard_constraints:
    head=rf"(({'|'.join(REFERENCE_HEADS)})-)?TR[1-5]",


TEST_SETS = test_set_paths(range(1, 6))


rule evaluate_head:
    """One head on the five test sets and on its own VALi (``{head}_VAL.csv``, where the
    tables choose its deployable threshold): one job loads the features and the head once."""
    input:
        model="results/heads/{head}.pt",
        tracklets=lambda w: TEST_SETS + [own_validation_set(w.head)],
        features=FEATURES,
    output:
        expand("results/roc/{{head}}_TS{j}.csv", j=range(1, 6)) + ["results/roc/{head}_VAL.csv"],
    params:
        code=code_version("evaluate"),
    threads: 1
    resources:
        mem_mb=2500,
        runtime=30,
    benchmark:
        "results/benchmarks/evaluate_head/{head}.tsv"
    log:
        "results/logs/roc/{head}.log",
    shell:
        evaluate_shell("{input.model:q}")


rule evaluate_single_shot:
    """The single-shot DoAS of x0 against the most recent observation x1 (paper Sec. 6.2)."""
    input:
        tracklets=TEST_SETS,
        features=FEATURES,
    output:
        expand("results/roc/ssdoas_TS{j}.csv", j=range(1, 6)),
    params:
        code=code_version("evaluate"),
    threads: 1
    resources:
        mem_mb=2500,
        runtime=30,
    benchmark:
        "results/benchmarks/evaluate_single_shot/ssdoas.tsv"
    log:
        "results/logs/roc/ssdoas.log",
    shell:
        evaluate_shell("ssdoas")


rule tables:
    """Tables 2 and 3 of the paper: maximum F1 and accuracy with their thresholds (over
    every ROC point and over the paper's 0.05 grid), each trained head's value at the
    threshold chosen on its own VALi, and the AUC of every cell."""
    input:
        MATRIX_ROCS + EXTRA_ROCS + VALIDATION_ROCS,
    output:
        f1=report("results/tables/f1.csv", caption="../report/f1.rst", category="Tables"),
        accuracy=report("results/tables/accuracy.csv", caption="../report/accuracy.rst",
                        category="Tables"),
        auc=report("results/tables/auc.csv", caption="../report/auc.rst", category="Tables"),
        f1_md="results/tables/f1.md",
        accuracy_md="results/tables/accuracy.md",
        auc_md="results/tables/auc.md",
    params:
        code=code_version("tables"),
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    benchmark:
        "results/benchmarks/tables/matrix.tsv"
    log:
        "results/logs/tables/matrix.log",
    shell:
        "python -m msdoas tables --rocs {input:q} --out-dir results/tables 2> {log:q}"


rule roc_figures:
    """Figures 3 and 4 of the paper: ROC curves per model and per test set, with zooms."""
    input:
        MATRIX_ROCS + EXTRA_ROCS,
    output:
        [report(p, caption="../report/roc.rst", category="ROC curves") for p in ROC_FIGURES],
    params:
        code=code_version("roc-figures"),
    threads: 1
    resources:
        mem_mb=1500,
        runtime=15,
    benchmark:
        "results/benchmarks/roc_figures/roc.tsv"
    log:
        "results/logs/figures/roc.log",
    shell:
        "python -m msdoas roc-figures --rocs {input:q} --out-dir results/figures 2> {log:q}"
