"""The embed-detections stage (msdoas.detections): one Parquet file per detector copy of a
sequence, every det.txt line in file order with its box's feature; bad inputs refused
before anything is written."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from msdoas.crops import crops_by_frame
from msdoas.detections import check_shared_images, crop_all_copies, embed_detections
from msdoas.embedding.inference import InferenceSettings, embed
from msdoas.embedding.net import EmbeddingArch, VGG11Embedding, save_model
from msdoas.errors import MsdoasError
from msdoas.features import read_detection_features
from msdoas.modelio import ModelFileError
from msdoas.mot.formats import SeqInfo, write_seqinfo
from msdoas.mot.sequences import load_sequence

from conftest import tiny_sequence

#: The columns msdoas.features documents for results/detections/<base>/<sequence>.parquet.
DOCUMENTED = pa.schema([("det_row", pa.int64()), ("frame", pa.int32()),
                        ("x", pa.float64()), ("y", pa.float64()), ("w", pa.float64()),
                        ("h", pa.float64()), ("score", pa.float64()),
                        ("feature", pa.list_(pa.float32(), 1000))])
ARCH = EmbeddingArch(width=0.0625, fc=16, batch_norm=True)
# fp32 and eager, so features do not depend on the CPU; a batch of 64 makes the batches
# straddle the boundaries between the copies' detections.
SETTINGS = InferenceSettings(width=ARCH.width, fc=ARCH.fc, batch_norm=ARCH.batch_norm,
                             bf16=False, compile=False, inference_batch=64)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    """An untrained tiny embedding (seeded): its features tell crops apart, which is all the
    stage's bookkeeping needs (the trained ``tiny_model`` takes minutes to train)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, VGG11Embedding(ARCH))
    return path


@pytest.fixture(scope="module")
def copies(small_synth) -> list[Path]:
    """The three detector copies (DPM, FRCNN, SDP) of the small dataset's test sequence."""
    root, _, plans, _ = small_synth
    test = next(p for p in plans if p.split == "test")
    return sorted((root / "test").glob(f"{test.name}-*"))


def _shuffled_copy(folder: Path, where: Path, seed: int = 0) -> tuple[Path, np.ndarray]:
    """``folder`` with its det.txt lines in a random order (frames no longer sorted), the
    same images: (copy, order), line k of the copy being line order[k] of the original."""
    copy = where / folder.name
    (copy / "det").mkdir(parents=True)
    shutil.copy(folder / "seqinfo.ini", copy / "seqinfo.ini")
    (copy / "img1").symlink_to(folder / "img1", target_is_directory=True)
    lines = (folder / "det" / "det.txt").read_text().splitlines(keepends=True)
    order = np.random.default_rng(seed).permutation(len(lines))
    (copy / "det" / "det.txt").write_text("".join(lines[k] for k in order))
    return copy, order


def _own_features(folder: Path, model_path: Path) -> np.ndarray:
    """One copy's features computed on their own: its det.txt's crops, embedded alone."""
    from msdoas.embedding.net import load_model
    seq = load_sequence(folder)
    det = seq.read_det()
    pixels = crops_by_frame(seq, det["frame"].to_numpy(), det[["x", "y", "w", "h"]].to_numpy())
    return embed(load_model(model_path, torch.device("cpu")), pixels, torch.device("cpu"),
                 batch=len(pixels))


def test_one_file_per_copy_with_the_documented_columns_in_det_txt_order(copies, model_file,
                                                                        tmp_path):
    shuffled, order = _shuffled_copy(copies[1], tmp_path / "shuffled")
    folders = [*copies, shuffled]
    outs = [tmp_path / "out" / f"{k}-{f.name}.parquet" for k, f in enumerate(folders)]
    embed_detections(model_file, folders, outs, SETTINGS, "cpu", progress=False)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in outs)
    features = {}
    for folder, out in zip(folders, outs):
        table = pq.read_table(out)
        assert table.schema.remove_metadata() == DOCUMENTED, out
        det = load_sequence(folder).read_det()
        lines = (folder / "det" / "det.txt").read_text().splitlines()
        assert table.num_rows == len(det) == len(lines) > 0
        stored = table.drop(["feature"]).to_pandas()
        assert stored["det_row"].tolist() == list(range(len(det)))
        for column in ["frame", "x", "y", "w", "h", "score"]:  # each row is its det.txt line
            np.testing.assert_array_equal(stored[column].to_numpy(), det[column].to_numpy())
        features[folder] = read_detection_features(out, det)  # the tracker's reader takes it
        assert np.isfinite(features[folder]).all()
    # Each row's feature is that of its own box: the copies embedded together give what
    # each gives embedded alone, in its det.txt's order.
    for folder in copies:
        np.testing.assert_allclose(features[folder], _own_features(folder, model_file),
                                   rtol=1e-4, atol=1e-5)
    original = features[copies[1]]
    assert not np.allclose(features[shuffled], original, atol=1e-3)  # so order shows
    np.testing.assert_allclose(features[shuffled], original[order], rtol=1e-4, atol=1e-5)


def test_a_copy_without_detections_gets_an_empty_file(copies, model_file, tmp_path):
    empty = tmp_path / "empty" / copies[0].name
    (empty / "det").mkdir(parents=True)
    shutil.copy(copies[0] / "seqinfo.ini", empty / "seqinfo.ini")
    (empty / "img1").symlink_to(copies[0] / "img1", target_is_directory=True)
    (empty / "det" / "det.txt").write_text("")
    outs = [tmp_path / "empty.parquet", tmp_path / "full.parquet"]
    embed_detections(model_file, [empty, copies[1]], outs, SETTINGS, "cpu", progress=False)
    table = pq.read_table(outs[0])
    assert table.num_rows == 0 and table.schema.remove_metadata() == DOCUMENTED
    assert pq.read_table(outs[1]).num_rows == len(load_sequence(copies[1]).read_det())


def test_crop_all_copies_keeps_each_copys_rows_together_and_in_order(copies):
    seqs = [load_sequence(c) for c in copies[:2]]
    dets, pixels = crop_all_copies(seqs)
    assert [len(d) for d in dets] == [len(s.read_det()) for s in seqs]
    assert pixels.shape == (sum(map(len, dets)), 128, 64, 3) and pixels.dtype == np.uint8
    assert all(d.index.tolist() == list(range(len(d))) for d in dets)
    second = seqs[1].read_det()
    own = crops_by_frame(seqs[1], second["frame"].to_numpy(),
                         second[["x", "y", "w", "h"]].to_numpy())
    np.testing.assert_array_equal(pixels[len(dets[0]):], own)


def test_one_out_file_is_needed_per_copy(copies, model_file, tmp_path):
    with pytest.raises(MsdoasError, match="one --out file per --sequence-dirs folder"):
        embed_detections(model_file, copies, [tmp_path / "a.parquet"], SETTINGS, "cpu",
                         progress=False)
    assert list(tmp_path.iterdir()) == []


def test_copies_that_do_not_share_frames_are_refused(copies, tmp_path, model_file):
    other = tmp_path / "other" / copies[1].name
    shutil.copytree(copies[1], other, ignore=shutil.ignore_patterns("img1"))
    (other / "img1").symlink_to(copies[1] / "img1", target_is_directory=True)
    info = load_sequence(copies[1]).info
    write_seqinfo(other / "seqinfo.ini", SeqInfo(info.name, info.im_dir, info.frame_rate,
                                                 info.seq_length, info.im_width + 2,
                                                 info.im_height, info.im_ext))
    with pytest.raises(MsdoasError, match=rf"{re.escape(str(other))}: seqinfo.ini differs from "
                       rf"{re.escape(str(copies[0]))}"):
        check_shared_images([load_sequence(copies[0]), load_sequence(other)])
    outs = [tmp_path / "a.parquet", tmp_path / "b.parquet"]
    with pytest.raises(MsdoasError, match="detector copies must share frames"):
        embed_detections(model_file, [copies[0], other], outs, SETTINGS, "cpu", progress=False)
    assert not any(p.exists() for p in outs)
    check_shared_images([load_sequence(c) for c in copies])  # the real copies pass


def test_a_model_of_another_architecture_is_refused(copies, model_file, tmp_path):
    other = InferenceSettings(width=0.125, fc=16, batch_norm=True, bf16=False, compile=False)
    out = tmp_path / "d.parquet"
    with pytest.raises(ModelFileError, match=rf"{re.escape(str(model_file))}: built as .*config asks for"):
        embed_detections(model_file, copies[:1], [out], other, "cpu", progress=False)
    assert not out.exists()


def test_embed_detections_stops_on_a_missing_image(tmp_path):
    """Through the CLI: a plain message naming the image, no traceback, no file."""
    folder = tiny_sequence(tmp_path, "NOIMG", 3, ["1,-1,10,10,12,20,0.9", "3,-1,11,10,12,20,0.9"])
    (folder / "img1" / "000003.jpg").unlink()
    save_model(tmp_path / "model.pt", VGG11Embedding(EmbeddingArch(0.0625, 16, True)))
    settings = '{"width": 0.0625, "fc": 16, "batch_norm": true, "bf16": false}'
    done = subprocess.run([sys.executable, "-m", "msdoas", "embed-detections",
                           "--model", str(tmp_path / "model.pt"),
                           "--sequence-dirs", str(folder), "--settings", settings,
                           "--out", str(tmp_path / "d.parquet")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "000003.jpg: frame image missing or unreadable" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "d.parquet").exists()
