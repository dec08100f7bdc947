"""What the workflow learns from, tracks and tunes on: the identity protocol of the
synthetic default and the half protocol of a real root as downloaded."""

from __future__ import annotations

import copy
import shutil

import pytest

from msdoas import pipeline
from msdoas.config import load_config


@pytest.fixture(scope="module")
def config() -> dict:
    return load_config()


def test_the_synthetic_default_tracks_its_test_folder_and_tunes_on_val(config):
    assert pipeline.protocol(config) == pipeline.IDENTITY
    tracked = pipeline.tracked_sequences(config)
    assert {ref.split for ref in tracked} == {"test"} and len(tracked) == 21
    assert all(ref.frames is None for ref in tracked)
    learning = pipeline.learning_sequences(config)
    assert {ref.split for ref in learning} == {"train", "test"}  # identities, not frames
    count = config["synth"]["val_sequences"]
    assert [ref.base for ref in pipeline.validation_sequences(config)][::3] == [
        f"SYN-{15 + k}" for k in range(count)]  # numbered after test/


@pytest.fixture()
def downloaded(tmp_path, real_root) -> dict:
    """MOT17 as downloaded: train/ with gt, test/ without."""
    root = tmp_path / "MOT17"
    for name in ("TUD-Campus", "TUD-Stadtmitte"):
        shutil.copytree(real_root / name, root / "train" / name)
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", root / "test" / "MOT17-02-FRCNN")
    shutil.rmtree(root / "test" / "MOT17-02-FRCNN" / "gt")
    config = copy.deepcopy(load_config())
    config["dataset"]["root"] = str(root)
    return config


def test_a_downloaded_root_learns_from_first_halves_and_tracks_second_halves(downloaded):
    assert pipeline.protocol(downloaded) == pipeline.HALF
    learning = {ref.name: ref.frames for ref in pipeline.learning_sequences(downloaded)}
    assert learning == {"TUD-Campus": (1, 36), "TUD-Stadtmitte": (1, 90)}
    tracked = {ref.name: (ref.split, ref.frames, ref.has_gt)
               for ref in pipeline.tracked_sequences(downloaded)}
    assert tracked == {"TUD-Campus": ("val-half", (37, 71), True),
                       "TUD-Stadtmitte": ("val-half", (91, 179), True),
                       "MOT17-02-FRCNN": ("test", None, False)}
    # Tuning frames: inside the learning halves, never in the tracked ones.
    tuning = {ref.name: ref.frames for ref in pipeline.validation_sequences(downloaded)}
    assert tuning == {"TUD-Campus": (19, 36), "TUD-Stadtmitte": (46, 90)}
    for name, (first, last) in tuning.items():
        assert last < tracked[name][1][0]


def test_the_protocol_can_be_chosen(downloaded):
    downloaded["dataset"]["protocol"] = "identity"
    assert pipeline.protocol(downloaded) == pipeline.IDENTITY
    assert all(ref.frames is None for ref in pipeline.learning_sequences(downloaded))
    assert [ref.name for ref in pipeline.tracked_sequences(downloaded)] == ["MOT17-02-FRCNN"]


def test_a_train_sequence_too_short_to_halve_names_itself(tmp_path, real_root):
    root = tmp_path / "MOT17"
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", root / "train" / "MOT17-02-FRCNN")
    lines = (root / "train" / "MOT17-02-FRCNN" / "seqinfo.ini").read_text()
    (root / "train" / "MOT17-02-FRCNN" / "seqinfo.ini").write_text(
        lines.replace("seqLength=4", "seqLength=3"))
    config = copy.deepcopy(load_config())
    config["dataset"].update(root=str(root), protocol="half")
    with pytest.raises(ValueError, match="MOT17-02-FRCNN: a sequence of 3 frames"):
        pipeline.learning_sequences(config)


def test_a_real_root_under_the_half_protocol_tracks_with_its_own_tuned_settings(config,
                                                                               downloaded):
    """use_tuned auto: a real root's halves choose its settings; the synthetic default and
    the identity protocol track with the configured values; true/false force it."""
    assert pipeline.uses_tuned_settings(downloaded)
    assert not pipeline.uses_tuned_settings(config)
    downloaded["tracker"]["use_tuned"] = False
    assert not pipeline.uses_tuned_settings(downloaded)
    downloaded["tracker"]["use_tuned"] = "auto"
    downloaded["dataset"]["protocol"] = "identity"
    assert not pipeline.uses_tuned_settings(downloaded)
    synthetic = copy.deepcopy(config)
    synthetic["tracker"]["use_tuned"] = True
    assert pipeline.uses_tuned_settings(synthetic)
