"""One identity split (train / val / test), made once from the seed and reused by every step.

Identities are (seq, id) pairs. Identities of sequences in the dataset's ``test`` folder go
to ``test``, so that no test-sequence person is learnt from and the tracker is scored on
unseen people. Identities of the ``train`` folder are split into ``train`` and ``val``
(``split.val_fraction``). When no test-folder sequence has gt (real MOT17), a
``split.test_fraction`` of the train-folder identities goes to ``test`` instead.

Parquet schema of ``results/splits/identities.parquet``, one row per identity:
``seq`` (string), ``id`` (int32), ``folder`` (string: the dataset split folder),
``crops`` (int64: crops kept for it), ``split`` (string: train, val or test).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.atomic import atomic_path
from msdoas.config import StageSettings
from msdoas.errors import MsdoasError

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SplitSettings(StageSettings):
    """The ``split`` section and the seed."""

    val_fraction: float = 0.15
    test_fraction: float = 0.25
    seed: int = 17



def split_identities(crop_paths: list[Path], folders: list[str], out: Path,
                     settings: SplitSettings) -> pd.DataFrame:
    """Stage split: the identity split of every crops file's sequence (``folders``: the
    dataset folder, train or test, of each file), to Parquet."""
    from msdoas.crops import read_crop_meta
    if len(crop_paths) != len(folders):
        raise MsdoasError("give one --folders entry per crops file")
    metas, folder_of = [], {}
    for path, folder in zip(crop_paths, folders):
        meta = read_crop_meta(path)[["seq", "id"]]
        metas.append(meta)
        folder_of.update({seq: folder for seq in meta["seq"].unique()})
    table = make_identity_split(pd.concat(metas, ignore_index=True), folder_of,
                                settings.val_fraction, settings.test_fraction, settings.seed)
    with atomic_path(out) as tmp:
        table.to_parquet(tmp, index=False)
    log.info("identity split: %s", table.groupby("split")["crops"].agg(["size", "sum"])
             .to_dict("index"))
    return table


def make_identity_split(crops: pd.DataFrame, folder_of: Mapping[str, str], val_fraction: float,
                        test_fraction: float, seed: int) -> pd.DataFrame:
    """``crops`` needs columns seq and id; ``folder_of`` maps seq -> train/test folder."""
    missing = sorted(set(crops["seq"]) - set(folder_of))
    if missing:
        raise ValueError(f"no dataset folder known for sequences {missing}")
    table = (crops.groupby(["seq", "id"], sort=True).size().rename("crops").reset_index())
    table["id"] = table["id"].astype(np.int32)
    table["folder"] = table["seq"].map(folder_of)
    table["split"] = "train"
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
    from_test = table["folder"] == "test"
    table.loc[from_test, "split"] = "test"
    pool = np.flatnonzero(~from_test.to_numpy())
    order = pool[rng.permutation(len(pool))]
    n_test = 0 if from_test.any() else int(round(test_fraction * len(pool)))
    n_val = int(round(val_fraction * len(pool)))
    table.loc[table.index[order[:n_test]], "split"] = "test"
    table.loc[table.index[order[n_test:n_test + n_val]], "split"] = "val"
    for split in SPLITS:
        if not (table["split"] == split).any():
            raise ValueError(f"the identity split has no {split} identities "
                             f"({len(table)} identities in all): add sequences or change "
                             "split.val_fraction / split.test_fraction")
    return table[["seq", "id", "folder", "crops", "split"]]
