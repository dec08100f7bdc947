"""Three simulated public detectors standing for MOT17's DPM, FRCNN and SDP.

A detector sees what is visible: its recall falls with occlusion and with small size, its
boxes drift toward the visible part and carry localisation noise, and it adds false alarms
and duplicate boxes. The presets order recall SDP > FRCNN > DPM, as MOT17 does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from msdoas.synth.world import Camera


@dataclass(frozen=True)
class DetectorProfile:
    name: str
    max_recall: float  # recall of a large, fully visible person
    visibility_half: float  # visibility at which recall drops to half its maximum
    visibility_slope: float
    height_half_px: float  # box height at which recall drops to half its maximum
    height_slope: float  # per unit of log(height)
    location_noise: float  # std of centre and size noise, as a fraction of box height
    visible_pull: float  # 0: box of the whole person, 1: box of the visible pixels
    false_alarms_per_frame: float
    duplicate_rate: float
    score_scale: str  # "probability" (FRCNN, SDP) or "margin" (DPM's unbounded scores)


PROFILES: dict[str, DetectorProfile] = {
    "DPM": DetectorProfile("DPM", 0.82, 0.55, 12.0, 60.0, 5.0, 0.07, 0.6, 1.6, 0.06, "margin"),
    "FRCNN": DetectorProfile("FRCNN", 0.93, 0.38, 14.0, 42.0, 6.0, 0.04, 0.45, 0.6, 0.03,
                             "probability"),
    "SDP": DetectorProfile("SDP", 0.97, 0.28, 14.0, 32.0, 6.0, 0.03, 0.35, 0.4, 0.02,
                           "probability"),
}


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def detect(objects: pd.DataFrame, camera: Camera, n_frames: int, profile: DetectorProfile,
           rng: np.random.Generator) -> pd.DataFrame:
    """Simulate one detector on the per-frame object table.

    ``objects`` has one row per person-like object and frame: frame, left, top, right,
    bottom (full silhouette, 0-based inclusive pixels), vis_left .. vis_bottom (visible
    pixels, NaN if none) and visibility. Returns ``DET_COLUMNS`` with 1-based MOT boxes.
    """
    width, height = camera.width, camera.height
    seen = objects[objects["visibility"] > 0]
    full = seen[["left", "top", "right", "bottom"]].to_numpy(np.float64)
    vis = seen[["vis_left", "vis_top", "vis_right", "vis_bottom"]].to_numpy(np.float64)
    visible_h = vis[:, 3] - vis[:, 1] + 1
    visibility = seen["visibility"].to_numpy(np.float64)
    p = profile.max_recall * _sigmoid(profile.visibility_slope
                                      * (visibility - profile.visibility_half)) \
        * _sigmoid(profile.height_slope * (np.log(visible_h) - np.log(profile.height_half_px)))
    hit = rng.random(len(seen)) < p
    pull = profile.visible_pull
    box = (1 - pull) * full[hit] + pull * vis[hit]
    bh = np.maximum(box[:, 3] - box[:, 1] + 1, 2)
    noise = rng.normal(0, profile.location_noise, size=(hit.sum(), 4)) * bh[:, None]
    cx = (box[:, 0] + box[:, 2]) / 2 + noise[:, 0] * 0.5
    cy = (box[:, 1] + box[:, 3]) / 2 + noise[:, 1]
    w = (box[:, 2] - box[:, 0] + 1) * np.exp(noise[:, 2] / bh * 1.5)
    h = bh * np.exp(noise[:, 3] / bh)
    logit = np.log(p / (1 - p))
    quality = logit[hit] + rng.normal(0, 0.9, size=hit.sum())
    frames = seen["frame"].to_numpy()[hit]
    rows = [pd.DataFrame({"frame": frames, "cx": cx, "cy": cy, "w": w, "h": h, "q": quality})]

    # Duplicates: a second, shifted and rescaled box on the same person, scored lower.
    dup = rng.random(len(frames)) < profile.duplicate_rate
    if dup.any():
        s = rng.uniform(0.8, 1.2, size=dup.sum())
        rows.append(pd.DataFrame({
            "frame": frames[dup], "cx": cx[dup] + rng.normal(0, 0.08, dup.sum()) * h[dup],
            "cy": cy[dup] + rng.normal(0, 0.08, dup.sum()) * h[dup], "w": w[dup] * s,
            "h": h[dup] * s, "q": quality[dup] - rng.uniform(0.5, 2.5, dup.sum())}))

    # False alarms: person-sized boxes standing on the ground anywhere in view.
    n_fa = rng.poisson(profile.false_alarms_per_frame, size=n_frames)
    fa_frames = np.repeat(np.arange(1, n_frames + 1), n_fa)
    if len(fa_frames):
        low = max(camera.horizon + 0.05 * height, 0.1 * height)
        foot = rng.uniform(low, height * 1.02, size=len(fa_frames))
        fh = camera.person_height_at_row(foot) * rng.uniform(0.5, 1.3, size=len(fa_frames))
        rows.append(pd.DataFrame({
            "frame": fa_frames, "cx": rng.uniform(0, width, size=len(fa_frames)),
            "cy": foot - fh / 2, "w": fh * rng.uniform(0.3, 0.5, size=len(fa_frames)), "h": fh,
            "q": rng.normal(-2.0, 1.2, size=len(fa_frames))}))
    det = pd.concat(rows, ignore_index=True)

    # Clip to the image (detectors report boxes inside it), drop slivers.
    x0 = np.clip(det["cx"] - det["w"] / 2, 0, width - 1)
    x1 = np.clip(det["cx"] + det["w"] / 2, 0, width - 1)
    y0 = np.clip(det["cy"] - det["h"] / 2, 0, height - 1)
    y1 = np.clip(det["cy"] + det["h"] / 2, 0, height - 1)
    keep = ((x1 - x0) >= 3) & ((y1 - y0) >= 6)
    q = det["q"].to_numpy()
    score = _sigmoid(q) if profile.score_scale == "probability" else 0.6 * q + 0.3
    out = pd.DataFrame({"frame": det["frame"].astype(np.int32), "x": x0 + 1, "y": y0 + 1,
                        "w": x1 - x0 + 1, "h": y1 - y0 + 1, "score": score})[keep.to_numpy()]
    return out.sort_values(["frame", "x"], kind="stable").reset_index(drop=True)
