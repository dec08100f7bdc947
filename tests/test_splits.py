"""The identity split (msdoas.splits): disjoint, complete, stable under a seed, and the
stage that reads the crops files."""

from __future__ import annotations

import pandas as pd
import pytest

from msdoas.errors import MsdoasError
from msdoas.splits import SplitSettings, make_identity_split, split_identities


def _crops_table(counts: dict[str, int]) -> pd.DataFrame:
    rows = [(seq, ident) for seq, n in counts.items() for ident in range(1, n + 1)
            for _ in range(3)]
    return pd.DataFrame(rows, columns=["seq", "id"])


def test_split_is_disjoint_complete_and_stable():
    crops = _crops_table({"A": 30, "B": 25, "C": 20})
    folders = {"A": "train", "B": "train", "C": "test"}
    table = make_identity_split(crops, folders, 0.2, 0.25, seed=7)
    again = make_identity_split(crops, folders, 0.2, 0.25, seed=7)
    pd.testing.assert_frame_equal(table, again)
    assert len(table) == 75 and not table.duplicated(["seq", "id"]).any()
    assert set(table.loc[table["seq"] == "C", "split"]) == {"test"}
    train_folder = table[table["folder"] == "train"]
    assert (train_folder["split"] == "val").sum() == 11  # round(0.2 * 55)
    assert set(train_folder["split"]) == {"train", "val"}
    assert (table["crops"] == 3).all()
    other = make_identity_split(crops, folders, 0.2, 0.25, seed=8)
    assert not other["split"].equals(table["split"])


def test_split_without_test_gt_takes_a_test_share_of_train():
    crops = _crops_table({"A": 40})
    table = make_identity_split(crops, {"A": "train"}, 0.1, 0.25, seed=1)
    assert table["split"].value_counts().to_dict() == {"train": 26, "test": 10, "val": 4}
    with pytest.raises(ValueError, match="no val identities"):
        make_identity_split(crops, {"A": "train"}, 0.0, 0.25, seed=1)


def test_split_identities_reads_the_crops_files(tmp_path):
    import numpy as np

    from msdoas.crops import write_crops
    paths, folders, tables = [], [], {}
    for seq, n, folder in (("A", 30, "train"), ("B", 25, "train"), ("C", 20, "test")):
        ids = np.repeat(np.arange(1, n + 1, dtype=np.int32), 3)
        meta = pd.DataFrame({"seq": seq, "frame": np.tile(np.arange(1, 4, dtype=np.int32), n),
                             "id": ids, "x": 1.0, "y": 1.0, "w": 10.0, "h": 20.0,
                             "visibility": np.ones(len(ids), np.float32)})
        paths.append(tmp_path / f"{seq}.parquet")
        write_crops(paths[-1], meta, np.zeros((len(ids), 128, 64, 3), np.uint8))
        folders.append(folder)
        tables[seq] = meta
    settings = SplitSettings(val_fraction=0.2, test_fraction=0.25, seed=7)
    table = split_identities(paths, folders, tmp_path / "split.parquet", settings)
    crops = pd.concat([t[["seq", "id"]] for t in tables.values()], ignore_index=True)
    want = make_identity_split(crops, {"A": "train", "B": "train", "C": "test"}, 0.2, 0.25,
                               seed=7)
    pd.testing.assert_frame_equal(table, want)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "split.parquet"), want)
    with pytest.raises(MsdoasError, match="one --folders entry per crops file"):
        split_identities(paths, folders[:2], tmp_path / "x.parquet", settings)
