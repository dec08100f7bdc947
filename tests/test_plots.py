"""Previews and figures (msdoas.plots)."""

from __future__ import annotations

import shutil

import cv2
import numpy as np

from msdoas.plots import render_preview


def test_a_sequence_without_gt_previews_its_detections(real_root, tmp_path):
    """A MOT17 test sequence has no gt: its preview draws the detections instead."""
    with_gt = tmp_path / "with" / "MOT17-02-FRCNN"
    shutil.copytree(real_root / "MOT17-02-FRCNN-mini", with_gt)
    without = tmp_path / "without" / "MOT17-02-FRCNN"
    shutil.copytree(with_gt, without)
    shutil.rmtree(without / "gt")
    render_preview(with_gt, tmp_path / "gt.jpg", frames=2)
    render_preview(without, tmp_path / "det.jpg", frames=2)
    gt_sheet = cv2.imread(str(tmp_path / "gt.jpg"))
    det_sheet = cv2.imread(str(tmp_path / "det.jpg"))
    assert gt_sheet.shape == det_sheet.shape
    # Different boxes are drawn on the same frames.
    assert np.abs(gt_sheet.astype(int) - det_sheet.astype(int)).mean() > 1.0
