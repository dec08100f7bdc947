"""The synthetic MOT17-like world: layout, determinism, visibility, detectors, appearance."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

from msdoas.errors import ConfigError
from msdoas.mot.formats import DISTRACTOR, PEDESTRIAN, STATIC_PERSON
from msdoas.mot.sequences import discover_sequences, unique_sequences
from msdoas.synth import SynthSettings, build_world, generate_sequence, plan_sequences
from msdoas.synth.appearance import make_lookalike, sample_appearance
from msdoas.synth.render import Sprite, compose, draw_person, place, visible_box
from msdoas.synth.world import count_identities


def test_validation_sequences_renumber_nothing_before_them():
    """val/ comes after test/: adding it leaves every train and test sequence as it was."""
    without = plan_sequences(SynthSettings(val_sequences=0), 17)
    with_val = plan_sequences(SynthSettings(val_sequences=3), 17)
    assert with_val[:len(without)] == without
    assert [p.split for p in with_val[len(without):]] == ["val"] * 3
    val = with_val[len(without):]
    assert val[0].moving_camera and (val[2].width, val[2].height) == (640, 480)


def test_default_plan_is_mot17_like():
    settings = SynthSettings()
    plans = plan_sequences(settings, 17)
    assert [p.split for p in plans] == ["train"] * 7 + ["test"] * 7 + ["val"] * 3
    assert [p.name for p in plans] == [f"SYN-{i:02d}" for i in range(1, 18)]
    for split in ("train", "test"):
        in_split = [p for p in plans if p.split == split]
        assert sum(p.moving_camera for p in in_split) >= 1
        assert {(p.width, p.height) for p in in_split} == {(960, 540), (640, 480)}
    identities = sum(count_identities(build_world(p, 17)[1]) for p in plans
                     if p.split == "train")
    assert identities >= 250


def test_layout_is_motchallenge_and_readers_accept_it(small_synth):
    root, settings, plans, stats = small_synth
    found = discover_sequences(root)
    assert sorted(s.name for s in found) == sorted(
        f"{p.name}-{d}" for p in plans for d in settings.detectors)
    unique = unique_sequences(found)
    assert sorted(s.name for s in unique) == sorted(f"{p.name}-FRCNN" for p in plans)
    for seq in found:
        seq.check_images()
        gt, det = seq.read_gt(), seq.read_det()
        assert seq.info.seq_length == 60 and (seq.info.im_width, seq.info.im_height) == (640, 360)
        assert len(gt) > 200 and len(det) > 100
        assert gt["visibility"].between(0, 1).all() and (gt["visibility"] < 0.9).any()
        assert set(gt.loc[gt["consider"] == 0, "class"]) <= {STATIC_PERSON, DISTRACTOR}
        assert set(gt.loc[gt["consider"] == 1, "class"]) == {PEDESTRIAN}
    # The detector copies share image files (hard links) and gt; their det.txt differ.
    copies = [s for s in found if s.base == plans[0].name]
    first = copies[0].image_path(1)
    for other in copies[1:]:
        assert os.path.samefile(first, other.image_path(1)) or \
            first.read_bytes() == other.image_path(1).read_bytes()
        assert other.gt_path.read_bytes() == copies[0].gt_path.read_bytes()
    assert len({c.det_path.read_bytes() for c in copies}) == len(copies)
    assert stats[0].identities == len(np.unique(copies[0].read_gt()["id"]))


def _assert_same_files(root_a, root_b, name: str, detectors) -> None:
    """Every detector copy of train sequence ``name`` has the same files under both roots."""
    for det in detectors:
        a = root_a / "train" / f"{name}-{det}"
        b = root_b / "train" / f"{name}-{det}"
        for rel in ("gt/gt.txt", "det/det.txt", "seqinfo.ini", "img1/000001.jpg",
                    "img1/000060.jpg"):
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_same_seed_gives_byte_identical_files(small_synth, tmp_path):
    root, settings, plans, _ = small_synth
    generate_sequence(plans[0], settings, 5, tmp_path, progress=False)
    _assert_same_files(root, tmp_path, plans[0].name, settings.detectors)
    other = tmp_path / "other"
    generate_sequence(plan_sequences(settings, 6)[0], settings, 6, other, progress=False)
    assert (other / "train" / f"{plans[0].name}-FRCNN" / "gt" / "gt.txt").read_bytes() != \
        (root / "train" / f"{plans[0].name}-FRCNN" / "gt" / "gt.txt").read_bytes()


def test_no_staging_leftovers(small_synth):
    root = small_synth[0]
    assert not [p for p in root.rglob(".*staging*")]


def _rect_sprite(left: int, top: int, width: int, height: int, value: int) -> Sprite:
    image = np.full((height, width, 3), value, np.uint8)
    return Sprite(image=image, mask=np.ones((height, width), bool), left=left, top=top)


def test_visibility_counts_occluded_and_off_frame_pixels():
    background = np.zeros((100, 100, 3), np.uint8)
    person = _rect_sprite(10, 10, 20, 40, 50)
    occluder = _rect_sprite(10, 10, 10, 40, 200)  # covers the left half, drawn nearer
    edge = _rect_sprite(90, 0, 20, 10, 90)  # half of it lies beyond the right border
    composition = compose(background, [person, occluder, edge])
    assert composition.area.tolist() == [800, 400, 200]
    assert composition.visible.tolist() == [400, 400, 100]
    assert visible_box(composition, 0, person) == (20, 10, 29, 49)
    assert composition.frame[30, 15, 0] == 200 and composition.frame[30, 25, 0] == 50


def test_visibility_of_a_drawn_person_matches_its_silhouette():
    rng = np.random.default_rng(0)
    image, mask, fx, fy = draw_person(sample_appearance(rng), 120, "right", 0.7, 1.0)
    person = place(image, mask, fx, fy, 100, 150)
    wall_top = person.top + 60  # a wall hides every row from 60 pixels below the head down
    wall = _rect_sprite(0, wall_top, 200, 200, 255)
    composition = compose(np.zeros((200, 200, 3), np.uint8), [person, wall])
    expected = mask[:60].sum() / mask.sum()
    assert composition.visible[0] / composition.area[0] == pytest.approx(expected)
    assert 0.2 < expected < 0.8


def _recall(gt: pd.DataFrame, det: pd.DataFrame) -> float:
    """Share of evaluated gt boxes matched one-to-one at IoU >= 0.5, frame by frame."""
    gt = gt[gt["consider"] == 1]
    hits = 0
    for frame, g in gt.groupby("frame"):
        d = det[det["frame"] == frame]
        if d.empty:
            continue
        a = g[["x", "y", "w", "h"]].to_numpy()[:, None, :]
        b = d[["x", "y", "w", "h"]].to_numpy()[None, :, :]
        iw = np.clip(np.minimum(a[..., 0] + a[..., 2], b[..., 0] + b[..., 2])
                     - np.maximum(a[..., 0], b[..., 0]), 0, None)
        ih = np.clip(np.minimum(a[..., 1] + a[..., 3], b[..., 1] + b[..., 3])
                     - np.maximum(a[..., 1], b[..., 1]), 0, None)
        inter = iw * ih
        iou = inter / (a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter)
        rows, cols = linear_sum_assignment(-iou)
        hits += int((iou[rows, cols] >= 0.5).sum())
    return hits / len(gt)


def test_detector_recall_orders_sdp_over_frcnn_over_dpm(small_synth):
    root = small_synth[0]
    recall = {}
    for det in ("DPM", "FRCNN", "SDP"):
        recalls = [_recall(s.read_gt(), s.read_det()) for s in discover_sequences(root)
                   if s.detector == det]
        recall[det] = float(np.mean(recalls))
    assert recall["SDP"] > recall["FRCNN"] > recall["DPM"] > 0.1, recall


def test_lookalikes_differ_in_exactly_one_small_detail():
    rng = np.random.default_rng(1)
    details = {"shoes", "logo", "hat", "bag", "hair", "long_hair"}
    for _ in range(200):
        original = sample_appearance(rng)
        twin = make_lookalike(original, rng)
        changed = {f.name for f in dataclasses.fields(original)
                   if getattr(original, f.name) != getattr(twin, f.name)}
        assert changed and changed <= details
        assert len(changed - {"long_hair"}) == 1 or changed == {"long_hair"}


def test_settings_reject_unknown_keys():
    with pytest.raises(ConfigError, match=r"SynthSettings: unknown settings \['frame'\]. "
                                          "Allowed: train_sequences"):
        SynthSettings.from_config({"frame": [1, 2]})


def test_a_planned_job_generates_the_same_files(small_synth, tmp_path):
    """What the rule runs (one planned sequence as JSON) equals generating it directly."""
    from msdoas.synth import generate_job, job_to_json
    root, settings, plans, _ = small_synth
    generate_job(job_to_json(plans[0], settings, 5), tmp_path, progress=False)
    _assert_same_files(root, tmp_path, plans[0].name, settings.detectors)


def test_generate_named_refuses_an_unplanned_sequence(tmp_path):
    from msdoas.config import load_config
    from msdoas.synth import generate_named
    with pytest.raises(ConfigError, match=r"unknown sequence\(s\) \['SYN-99'\]; planned: "
                                          "SYN-01, SYN-02"):
        generate_named(load_config(), tmp_path, ["SYN-99"], progress=False)
    assert not any(tmp_path.iterdir())
