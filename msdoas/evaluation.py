"""The 5x5 evaluation (paper Sec. 6.2, Tables 2-3, Figs. 3-4): every head on every test set,
the single-shot baseline, the tables and the ROC figures. The ROC maths is :mod:`msdoas.roc`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from msdoas.errors import MsdoasError
from msdoas.roc import best_of, roc_table, value_at

log = logging.getLogger(__name__)

SINGLE_SHOT = "ssdoas"  # the single-shot baseline's model name in ROC file names
SINGLE_SHOT_LABEL = "SS-DoAS"  # and its label in figures and tables
VALIDATION = "VAL"  # a trained head's own VALi in ROC file names, e.g. TR4_VAL.csv
#: the row labels of the reference heads (msdoas.settings.REFERENCE_HEADS), by name prefix
REFERENCE_LABELS = {
    "concat": "literal concat head",
    "distances": "distance-set MLP",
    "lstm": "default + the LSTM and interaction branches",
    "paper": "paper architecture (LSTM + interaction contrast, Adagrad)",
}


def display_name(model: str) -> str:
    """Row labels of the tables: TRi heads, the single-shot baseline, the reference heads
    (``<name>-TRi``)."""
    if model == SINGLE_SHOT:
        return f"{SINGLE_SHOT_LABEL} (single-shot, Euclidean)"
    name, _, train_set = model.rpartition("-")
    if name in REFERENCE_LABELS:
        return f"{REFERENCE_LABELS[name]} ({train_set})"
    return model


def _metric_cells(rocs, model: str, test: str, metric: str) -> dict[str, float]:
    """The cells of one (model, test set): the maximum of ``metric`` and its threshold, the
    maximum over the paper's grid, and (``_val``) the value at the threshold that maximises
    it on the model's own VALi, where the model has one: the number a user deploys."""
    roc = rocs[(model, test)]
    value, threshold = best_of(roc, metric)
    cells = {test: round(100 * value, 2), f"{test}_th": round(threshold, 3),
             f"{test}_grid": round(100 * best_of(roc, metric, grid_only=True)[0], 2)}
    if (model, VALIDATION) in rocs:
        chosen = best_of(rocs[(model, VALIDATION)], metric)[1]
        cells[f"{test}_val"] = round(100 * value_at(roc, metric, chosen), 2)
    return cells


def matrix_table(rocs: dict[tuple[str, str], "object"], metric: str):
    """Rows = models, columns = test sets: the maximum of ``metric`` over every ROC point
    and its threshold (``TSj``, ``TSj_th``), over the paper's threshold grid alone
    (``TSj_grid``, multiples of 0.05, to compare with the paper) and at the threshold
    chosen on the model's VALi (``TSj_val``, empty for the single-shot baseline); ``metric``
    ``auc``: the area under the ROC curve."""
    import pandas as pd

    models = list(dict.fromkeys(m for m, _ in rocs))
    tests = sorted(dict.fromkeys(t for _, t in rocs if t != VALIDATION))
    rows = []
    for model in models:
        row: dict[str, object] = {"model": display_name(model)}
        for test in tests:
            if (model, test) not in rocs:
                continue
            if metric == "auc":
                row[test] = round(100 * float(rocs[(model, test)]["auc"].iloc[0]), 2)
            else:
                row.update(_metric_cells(rocs, model, test, metric))
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(row, test: str) -> str:
    if test not in row or row[test] != row[test]:
        return ""
    if f"{test}_th" not in row:  # AUC
        return f"{row[test]:.2f}"
    text = f"{row[test]:.2f} (th={row[f'{test}_th']:.3g}; grid {row[f'{test}_grid']:.2f}"
    deployed = row.get(f"{test}_val")
    if deployed is not None and deployed == deployed:
        text += f"; at VAL th {deployed:.2f}"
    return text + ")"


def matrix_markdown(table, title: str) -> str:
    tests = [c for c in table.columns
             if c != "model" and not c.endswith(("_th", "_grid", "_val"))]
    lines = [f"# {title}", "", "| model | " + " | ".join(tests) + " |",
             "|---|" + "---|" * len(tests)]
    for _, row in table.iterrows():
        lines.append(f"| {row['model']} | " + " | ".join(_cell(row, t) for t in tests) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- stage entries


def roc_key(path: str | Path) -> tuple[str, str]:
    """(model, test set) of a ``results/roc/<MODEL>_<TS>.csv`` file name."""
    model, test = Path(path).stem.rsplit("_", 1)
    return model, test


def read_rocs(paths: list[Path]) -> dict[tuple[str, str], "object"]:
    """ROC tables keyed by (model, test set), in the order given."""
    import pandas as pd
    return {roc_key(p): pd.read_csv(p) for p in paths}


def _write_roc(scores: np.ndarray, labels: np.ndarray, out: Path, what: str) -> None:
    from msdoas.atomic import atomic_path
    table = roc_table(np.asarray(scores), labels)
    with atomic_path(out) as tmp:
        table.to_csv(tmp, index=False)
    f1, f1_th = best_of(table, "f1")
    accuracy, acc_th = best_of(table, "accuracy")
    log.info("%s: AUC %.4f, max F1 %.4f (th %.3f), max accuracy %.4f (th %.3f)", what,
             table["auc"].iloc[0], f1, f1_th, accuracy, acc_th)


def _score_sets(tracklets: list[Path], feature_paths: list[Path], outs: list[Path],
                model: str, scorer) -> None:
    """ROC file ``outs[k]`` of ``scorer(bank, set)`` on ``tracklets[k]``: the features of
    all the sets are loaded once, so one job scores a model on the five test sets."""
    from msdoas.features import load_tracklet_features
    if len(tracklets) != len(outs) or not tracklets:
        raise MsdoasError(f"evaluate: give one --out per --tracklets set, in the same order "
                          f"(got {len(tracklets)} sets and {len(outs)} outputs)")
    bank, sets = load_tracklet_features(tracklets, feature_paths)
    for path, data, out in zip(tracklets, sets, outs):
        _write_roc(scorer(bank, data), data.label, out, f"{model} on {path}")


def evaluate_head(head_path: Path, tracklets: list[Path], feature_paths: list[Path],
                  outs: list[Path]) -> None:
    """Stage evaluate: the ROC table of one head on each test set, ``outs[k]`` for
    ``tracklets[k]`` (``results/roc/``), the head loaded once."""
    from msdoas.head.model import load_head
    from msdoas.head.training import score
    head = load_head(head_path)
    _score_sets(tracklets, feature_paths, outs, str(head_path),
                lambda bank, data: score(head, bank, data))


def evaluate_single_shot(tracklets: list[Path], feature_paths: list[Path], outs: list[Path]
                         ) -> None:
    """Stage evaluate, baseline: the single-shot DoAS of x0 against the latest x1 on each
    test set (``outs[k]`` for ``tracklets[k]``)."""
    from msdoas.doas import single_shot_doas

    def single_shot(bank, data) -> np.ndarray:
        x = bank.matrix.numpy()
        return single_shot_doas(x[data.rows[:, 0]], x[data.rows[:, 1]])

    _score_sets(tracklets, feature_paths, outs, SINGLE_SHOT, single_shot)


TABLES = (("f1", "Maximum F1 score [%] and its threshold (grid: the maximum over the "
                 "paper's thresholds, multiples of 0.05; at VAL th: at the threshold "
                 "chosen on the head's own VALi)"),
          ("accuracy", "Maximum accuracy [%] and its threshold (grid: the maximum over the "
                       "paper's thresholds, multiples of 0.05; at VAL th: at the threshold "
                       "chosen on the head's own VALi)"),
          ("auc", "Area under the ROC curve [%]"))


def write_tables(roc_paths: list[Path], out_dir: Path) -> None:
    """Stage tables: the paper's Tables 2 and 3 (max F1, max accuracy) as CSV and Markdown."""
    from msdoas.atomic import atomic_path, write_text_atomic
    rocs = read_rocs(roc_paths)
    for metric, title in TABLES:
        table = matrix_table(rocs, metric)
        with atomic_path(Path(out_dir) / f"{metric}.csv") as tmp:
            table.to_csv(tmp, index=False)
        write_text_atomic(Path(out_dir) / f"{metric}.md", matrix_markdown(table, title))


def roc_figures(roc_paths: list[Path], out_dir: Path) -> None:
    """Stage roc-figures: the paper's Figs. 3 (one per head) and 4 (one per test set)."""
    from msdoas.plots import roc_figure
    rocs = read_rocs(roc_paths)
    models = list(dict.fromkeys(m for m, _ in rocs))
    tests = sorted(dict.fromkeys(t for _, t in rocs if t != VALIDATION))
    out = Path(out_dir)
    for model in models:
        if model.startswith("TR"):
            roc_figure({t: rocs[(model, t)] for t in tests if (model, t) in rocs},
                       f"model {model} on the five test sets", out / f"roc_{model}.png")
    for test in tests:
        curves = {(SINGLE_SHOT_LABEL if m == SINGLE_SHOT else m): rocs[(m, test)]
                  for m in models if (m, test) in rocs}
        roc_figure(curves, f"test set {test}", out / f"roc_{test}.png")


def seed_spread(roc_paths: list[Path], out_csv: Path, out_md: Path):
    """Stage seed-spread: per head (``TRi`` of ``TRi-seedS``) and test set, the mean and
    standard deviation (ddof 1) of the max accuracy [%] over the seeds."""
    import pandas as pd

    from msdoas.atomic import atomic_path, write_text_atomic
    rows = []
    for (model, test), roc in read_rocs(roc_paths).items():
        head, _, seed = model.partition("-seed")
        rows.append({"model": head, "seed": int(seed), "test": test,
                     "accuracy": 100 * best_of(roc, "accuracy")[0]})
    runs = pd.DataFrame(rows)
    spread = (runs.groupby(["model", "test"])["accuracy"].agg(["mean", "std", "count"])
              .round(2).reset_index().rename(columns={"count": "seeds"}))
    with atomic_path(out_csv) as tmp:
        spread.to_csv(tmp, index=False)
    lines = ["# Max accuracy [%] over the head seeds (mean +- sd)", "",
             "| model | test | mean +- sd | seeds |", "|---|---|---|---|"]
    lines += [f"| {r.model} | {r.test} | {r.mean:.2f} +- {r.std:.2f} | {r.seeds} |"
              for r in spread.itertuples(index=False)]
    write_text_atomic(out_md, "\n".join(lines) + "\n")
    return spread
