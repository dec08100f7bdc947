"""Box geometry shared by the tracker and the metrics: IoU and the xywh <-> xyah forms.

MOTChallenge boxes are ``x, y, w, h`` (top-left corner and size); the Kalman filter tracks
``cx, cy, a, h`` (centre, aspect w/h, height), as SORT and ByteTrack do. NumPy only, so the
tracker does not import the metrics' packages.
"""

from __future__ import annotations

import numpy as np


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of (n, 4) and (m, 4) x, y, w, h boxes."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0]),
                 0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1]),
                 0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def xywh_to_xyah(boxes: np.ndarray) -> np.ndarray:
    """(n, 4) x, y, w, h boxes -> (n, 4) cx, cy, a, h measurements."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    wh = boxes[:, 2:]
    return np.concatenate([boxes[:, :2] + wh / 2, wh[:, :1] / wh[:, 1:], wh[:, 1:]], axis=1)


def xyah_to_xywh(states: np.ndarray) -> np.ndarray:
    """(..., >=4) Kalman states -> (..., 4) x, y, w, h boxes."""
    h = states[..., 3:4]
    wh = np.concatenate([states[..., 2:3] * h, h], axis=-1)
    return np.concatenate([states[..., :2] - wh / 2, wh], axis=-1)
