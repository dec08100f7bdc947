"""The 5x5 evaluation (msdoas.evaluation): ROC files of the heads and the single-shot
baseline, their names, the paper's tables and the ROC figures."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from msdoas import evaluation
from msdoas.evaluation import SINGLE_SHOT, SINGLE_SHOT_LABEL, read_rocs, roc_key
from msdoas.roc import max_accuracy, roc_table


def test_roc_files_are_named_model_underscore_test_set(tmp_path):
    assert roc_key("results/roc/TR4_TS5.csv") == ("TR4", "TS5")
    assert roc_key(tmp_path / "concat-TR5_TS1.csv") == ("concat-TR5", "TS1")
    assert roc_key(f"{SINGLE_SHOT}_TS2.csv") == (SINGLE_SHOT, "TS2")
    assert SINGLE_SHOT == "ssdoas" and SINGLE_SHOT_LABEL == "SS-DoAS"
    rng = np.random.default_rng(1)
    paths = []
    for name in ("TR2_TS1", "ssdoas_TS1", "TR2_TS2"):
        labels = rng.random(50) < 0.5
        paths.append(tmp_path / f"{name}.csv")
        roc_table(np.clip(labels * 0.3 + rng.random(50) * 0.7, 0, 1), labels).to_csv(
            paths[-1], index=False)
    rocs = read_rocs(paths)
    assert list(rocs) == [("TR2", "TS1"), ("ssdoas", "TS1"), ("TR2", "TS2")]
    pd.testing.assert_frame_equal(rocs[("TR2", "TS2")], pd.read_csv(paths[2]))


def _write_random_roc(rng: np.random.Generator, path, n: int, separation: float):
    """Scores that separate balanced labels by ``separation``; their ROC table to ``path``."""
    labels = rng.random(n) < 0.5
    scores = np.round(np.clip(labels * separation + rng.random(n) * (1 - separation), 0, 1), 3)
    roc_table(scores, labels).to_csv(path, index=False)
    return scores, labels


def test_write_tables_gives_the_best_f1_and_accuracy_of_each_model_and_test_set(tmp_path):
    rng = np.random.default_rng(2)
    paths, best, grid_inputs = [], {}, {}
    for model in ("TR1", "TR2", SINGLE_SHOT, "concat-TR5"):
        for test in ("TS1", "TS2"):
            path = tmp_path / f"{model}_{test}.csv"
            scores, labels = _write_random_roc(rng, path, 120, 0.4)
            paths.append(path)
            best[(model, test)] = max_accuracy(scores, labels)
            grid_inputs[(model, test)] = (scores, labels)
    out = tmp_path / "tables"
    evaluation.write_tables(paths, out)
    accuracy = pd.read_csv(out / "accuracy.csv")
    assert accuracy["model"].tolist() == ["TR1", "TR2", f"{SINGLE_SHOT_LABEL} (single-shot, "
                                          "Euclidean)", "literal concat head (TR5)"]
    assert list(accuracy.columns) == ["model", "TS1", "TS1_th", "TS1_grid", "TS2", "TS2_th",
                                      "TS2_grid"]
    for row, model in zip(accuracy.itertuples(index=False), ("TR1", "TR2", SINGLE_SHOT,
                                                               "concat-TR5")):
        for test in ("TS1", "TS2"):
            value, threshold = best[(model, test)]
            assert getattr(row, test) == pytest.approx(round(100 * value, 2))
            assert getattr(row, f"{test}_th") == pytest.approx(round(threshold, 3))
            # The paper's grid (multiples of 0.05) is a subset of the ROC points.
            table = roc_table(*grid_inputs[(model, test)])
            grid = table[table["grid"]]
            assert getattr(row, f"{test}_grid") == pytest.approx(
                round(100 * grid["accuracy"].max(), 2))
            assert getattr(row, f"{test}_grid") <= getattr(row, test)
    f1 = pd.read_csv(out / "f1.csv")
    assert f1.shape == accuracy.shape and (f1[["TS1", "TS2"]] <= 100).all().all()
    markdown = (out / "accuracy.md").read_text()
    assert markdown.startswith("# Maximum accuracy [%] and its threshold (grid")
    assert "| TR1 | " in markdown and "; grid " in markdown and (out / "f1.md").is_file()
    auc = pd.read_csv(out / "auc.csv")
    assert list(auc.columns) == ["model", "TS1", "TS2"]
    for row, model in zip(auc.itertuples(index=False), ("TR1", "TR2", SINGLE_SHOT,
                                                          "concat-TR5")):
        assert row.TS1 == pytest.approx(round(100 * roc_table(*grid_inputs[(model, "TS1")])
                                              ["auc"].iloc[0], 2))


def test_evaluate_single_shot_and_a_head_write_their_roc_files(tmp_path):
    """One job per model scores every test set it is given, each to its own ROC file,
    exactly as one set at a time would."""
    import torch

    from msdoas.doas import single_shot_doas
    from msdoas.features import load_tracklet_features
    from msdoas.head.model import HeadArch, MSDoASHead, save_head
    from msdoas.head.training import score
    from test_features import write_feature_world
    names = ("TS1", "TS4")
    feature_paths, sets = write_feature_world(tmp_path, names)
    tracklets = [sets[n] for n in names]
    outs = [tmp_path / "roc" / f"{SINGLE_SHOT}_{n}.csv" for n in names]
    evaluation.evaluate_single_shot(tracklets, feature_paths, outs)
    for name, out in zip(names, outs):
        bank, (data,) = load_tracklet_features([sets[name]], feature_paths)
        x = bank.matrix.numpy()
        want = roc_table(single_shot_doas(x[data.rows[:, 0]], x[data.rows[:, 1]]), data.label)
        pd.testing.assert_frame_equal(pd.read_csv(out), want, check_dtype=False)
        # Prototypes plus small noise: well above chance; in formulation IV not perfect (the
        # latest observation x1 may be an intruder).
        assert 0.6 < want["auc"].iloc[0] <= 1.0
        if name == "TS4":
            assert want["auc"].iloc[0] < 1.0
    assert not pd.read_csv(outs[0]).equals(pd.read_csv(outs[1]))  # each set its own file
    torch.manual_seed(0)
    head = MSDoASHead(HeadArch(feature_dim=1000, hidden=8, contrast_hidden=4)).eval()
    save_head(tmp_path / "TR1.pt", head)
    outs = [tmp_path / "roc" / f"TR1_{n}.csv" for n in names]
    evaluation.evaluate_head(tmp_path / "TR1.pt", tracklets[::-1], feature_paths, outs[::-1])
    for name, out in zip(names, outs):
        bank, (data,) = load_tracklet_features([sets[name]], feature_paths)
        want = roc_table(score(head, bank, data), data.label)
        pd.testing.assert_frame_equal(pd.read_csv(out), want, check_dtype=False,
                                      check_exact=False, rtol=1e-5)


def test_evaluate_needs_one_output_per_test_set(tmp_path):
    from msdoas.errors import MsdoasError
    with pytest.raises(MsdoasError, match="one --out per --tracklets set"):
        evaluation.evaluate_single_shot([tmp_path / "TS1.parquet", tmp_path / "TS2.parquet"],
                                        [], [tmp_path / "ssdoas_TS1.csv"])
    assert not list(tmp_path.iterdir())


def test_seed_spread_gives_mean_and_sd_over_seeds(tmp_path):
    rng = np.random.default_rng(5)
    paths, accuracy = [], {}
    for seed in (1, 2, 3):
        for test in ("TS4", "TS5"):
            path = tmp_path / f"TR4-seed{seed}_{test}.csv"
            scores, labels = _write_random_roc(rng, path, 200, 0.5)
            paths.append(path)
            accuracy.setdefault(test, []).append(100 * max_accuracy(scores, labels)[0])
    spread = evaluation.seed_spread(paths, tmp_path / "s.csv", tmp_path / "s.md")
    assert spread[["model", "test", "seeds"]].values.tolist() == [["TR4", "TS4", 3],
                                                                   ["TR4", "TS5", 3]]
    for row in spread.itertuples(index=False):
        assert row.mean == pytest.approx(round(np.mean(accuracy[row.test]), 2))
        assert row.std == pytest.approx(round(np.std(accuracy[row.test], ddof=1), 2))
    assert "| TR4 | TS5 | " in (tmp_path / "s.md").read_text()


def test_a_heads_deployable_accuracy_uses_the_threshold_chosen_on_its_own_val(tmp_path):
    """``TSj_val``: the accuracy on TSj at the threshold that maximises it on the head's
    VALi (``<head>_VAL.csv``), never above the maximum; a model without a VAL ROC (the
    single-shot baseline) has none."""
    from msdoas.roc import counts_at
    rng = np.random.default_rng(5)
    paths, test_sets = [], {}
    for model, test in (("TR4", "TS1"), ("TR4", "VAL"), ("lstm-TR4", "TS1"),
                        ("lstm-TR4", "VAL"), (SINGLE_SHOT, "TS1")):
        paths.append(tmp_path / f"{model}_{test}.csv")
        test_sets[(model, test)] = _write_random_roc(rng, paths[-1], 200, 0.3)
    evaluation.write_tables(paths, tmp_path / "tables")
    accuracy = pd.read_csv(tmp_path / "tables" / "accuracy.csv").set_index("model")
    assert "VAL" not in accuracy.columns
    for model, label in (("TR4", "TR4"),
                         ("lstm-TR4", "default + the LSTM and interaction branches (TR4)")):
        chosen = max_accuracy(*test_sets[(model, "VAL")])[1]
        scores, labels = test_sets[(model, "TS1")]
        tp, _, tn, _ = counts_at(scores, labels, np.array([chosen]))
        want = round(100 * float(tp[0] + tn[0]) / len(scores), 2)
        assert accuracy.loc[label, "TS1_val"] == pytest.approx(want)
        assert accuracy.loc[label, "TS1_val"] <= accuracy.loc[label, "TS1"]
    assert np.isnan(accuracy.loc[f"{SINGLE_SHOT_LABEL} (single-shot, Euclidean)", "TS1_val"])
    assert "; at VAL th " in (tmp_path / "tables" / "accuracy.md").read_text()
