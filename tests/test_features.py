"""Features on disk and in memory (msdoas.features): the crop and detection feature files, the
feature bank the heads read tracklets from, and the feature width."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from msdoas import features
from msdoas.errors import MsdoasError
from msdoas.features import (FEATURE_DIM, FeatureBank, load_tracklet_features,
                             read_detection_features, read_features, tracklet_sequences,
                             write_detection_features, write_features)


def test_feature_size_is_the_embeddings():
    """The files' fixed width is what the embedding net's FC-8 gives."""
    from msdoas.embedding.net import EmbeddingArch, VGG11Embedding
    model = VGG11Embedding(EmbeddingArch(width=0.0625, fc=16, batch_norm=True))
    assert model.fc8.out_features == FEATURE_DIM == 1000
    assert features.DETECTION_SCHEMA.field("feature").type == pa.list_(pa.float32(), FEATURE_DIM)


def test_features_parquet_schema(tmp_path):
    meta = pd.DataFrame({"seq": ["S", "S"], "frame": np.array([1, 2], np.int32),
                         "id": np.array([4, 4], np.int32), "x": [1.0, 2.0], "y": [1.0, 2.0],
                         "w": [3.0, 3.0], "h": [6.0, 6.0],
                         "visibility": np.array([1.0, 0.5], np.float32)})
    values = np.random.default_rng(0).normal(size=(2, 1000)).astype(np.float32)
    path = tmp_path / "f.parquet"
    write_features(path, meta, np.array(["train", "val"]), values)
    schema = pq.read_schema(path)
    assert schema.field("feature").type == pa.list_(pa.float32(), 1000)
    assert schema.names[-3:] == ["crop_index", "split", "feature"]
    back_meta, back = read_features(path)
    np.testing.assert_array_equal(back, values)
    assert back_meta["split"].tolist() == ["train", "val"]
    assert back_meta["crop_index"].tolist() == [0, 1]
    assert len(pd.read_parquet(path)["feature"][0]) == 1000
    with pytest.raises(ValueError, match=r"features must be \(2, 1000\)"):
        write_features(tmp_path / "g.parquet", meta, np.array(["train", "val"]), values[:, :8])


def test_detection_features_round_trip_and_refuse_another_det_file(tmp_path):
    det = pd.DataFrame({"frame": [1, 1, 2], "id": -1, "x": [1.0, 5.0, 2.0],
                        "y": [1.0, 2.0, 3.0], "w": [10.0, 12.0, 10.0],
                        "h": [20.0, 24.0, 20.0], "score": [0.9, 0.2, 0.8]})
    values = np.random.default_rng(0).normal(size=(3, 1000)).astype(np.float32)
    path = tmp_path / "d.parquet"
    write_detection_features(path, det, values)
    stored = pd.read_parquet(path)
    assert stored["det_row"].tolist() == [0, 1, 2]
    np.testing.assert_array_equal(read_detection_features(path, det), values)
    moved = det.assign(x=det["x"] + 1)
    with pytest.raises(MsdoasError, match="not those of the det.txt"):
        read_detection_features(path, moved)
    with pytest.raises(MsdoasError, match="not a detection features file"):
        (tmp_path / "bad.parquet").write_bytes(b"PAR1 nothing")
        read_detection_features(tmp_path / "bad.parquet", det)


def test_feature_bank_resolves_rows_per_sequence():
    bank = FeatureBank({"B": np.ones((2, 3), np.float32), "A": np.zeros((4, 3), np.float32)})
    table = pd.DataFrame({"label": [1], "seq": [np.array(["B", "A"])],
                          "crop_index": [np.array([1, 3])]})
    data = bank.resolve(table)
    assert data.rows.tolist() == [[5, 3]]
    x0, history = bank.gather(data.rows)
    assert x0.tolist() == [[1, 1, 1]] and history.tolist() == [[[0, 0, 0]]]
    with pytest.raises(ValueError, match=r"features missing for sequences .*'C'"):
        bank.resolve(table.assign(seq=[np.array(["C", "A"])]))


# ------------------------------------------------------------------ tracklets and features


def write_feature_world(root: Path, set_names: tuple[str, ...] = ("TS4",), seed: int = 0,
                        dim_noise: float = 0.6) -> tuple[list[Path], dict[str, Path]]:
    """Crop features of a small world (identity prototypes plus noise, as the head tests
    use) as results/features/<seq>.parquet files, and tracklet sets built from its crops.
    Returns the feature files and the set files by name."""
    from msdoas.tracklets import TrackletSettings, build_set, write_tracklets
    from test_tracklets import make_world
    crops, identities = make_world(seed, sequences=3, people=12, min_len=30, max_len=60)
    rng = np.random.default_rng(seed)
    keys = crops["seq"] + ":" + crops["id"].astype(str)
    prototypes = {k: rng.normal(0, 0.05, FEATURE_DIM) for k in keys.unique()}
    values = (np.stack([prototypes[k] for k in keys])
              + rng.normal(0, dim_noise / 30, (len(crops), FEATURE_DIM))).astype(np.float32)
    split_of = {(s, i): sp for s, i, sp in identities[["seq", "id", "split"]].itertuples(
        index=False)}
    feature_paths = []
    for seq, rows in crops.groupby("seq").indices.items():
        part = crops.iloc[rows]
        meta = pd.DataFrame({"seq": part["seq"].to_numpy(),
                             "frame": part["frame"].to_numpy(np.int32),
                             "id": part["id"].to_numpy(np.int32), "x": 1.0, "y": 1.0,
                             "w": 10.0, "h": 20.0,
                             "visibility": np.ones(len(part), np.float32)})
        path = root / "features" / f"{seq}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_features(path, meta, np.array([split_of[(seq, i)] for i in part["id"]]),
                       values[rows])
        feature_paths.append(path)
    settings = TrackletSettings(T=6, F=4, S=2, N=2,
                                sizes=(("test", 400), ("train", 400), ("val", 200)))
    sets = {}
    for name in set_names:
        path = root / "tracklets" / f"{name}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_tracklets(path, build_set(name, crops, identities, settings, seed))
        sets[name] = path
    return feature_paths, sets


def test_load_tracklet_features_reads_the_sequences_the_sets_name(tmp_path):
    from msdoas.tracklets import read_tracklets
    feature_paths, sets = write_feature_world(tmp_path, ("TS4", "TR1"))
    named = tracklet_sequences(list(sets.values()))
    assert named <= {p.stem for p in feature_paths} and named
    extra = tmp_path / "features" / "UNUSED.parquet"
    write_features(extra, read_features(feature_paths[0])[0].assign(seq="UNUSED"),
                   np.full(len(read_features(feature_paths[0])[0]), "train"),
                   read_features(feature_paths[0])[1])
    bank, (test, train) = load_tracklet_features([sets["TS4"], sets["TR1"]],
                                                 [*feature_paths, extra])
    assert set(bank.offset) == named  # only the features the sets use are loaded
    table = read_tracklets(sets["TS4"])
    np.testing.assert_array_equal(test.label, table["label"].to_numpy())
    # Each resolved row is the feature of that (seq, crop_index).
    by_seq = {p.stem: read_features(p)[1] for p in feature_paths}
    seq = np.stack(table["seq"].to_numpy())
    crop = np.stack(table["crop_index"].to_numpy())
    for r in range(0, len(table), 37):
        x0, history = bank.gather(test.rows[r:r + 1])
        np.testing.assert_array_equal(x0[0].numpy(), by_seq[seq[r, 0]][crop[r, 0]])
        np.testing.assert_array_equal(history[0, -1].numpy(), by_seq[seq[r, -1]][crop[r, -1]])
    assert train.rows.shape == (len(read_tracklets(sets["TR1"])), 7)
