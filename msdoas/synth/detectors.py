"""Three simulated public detectors standing for MOT17's DPM, FRCNN and SDP.

A detector sees what is visible: its recall falls with occlusion and with small size, its
boxes drift toward the visible part and carry localisation noise, and it adds false alarms
and duplicate boxes. The presets order recall SDP > FRCNN > DPM, as MOT17 does.

Real detectors fail in time, not frame by frame, and so do these: each person has hidden
states that change slowly (stationary Gaussian AR(1) processes with a correlation time in
seconds, so a 14 frames/s sequence forgets as fast as a 30 frames/s one). One decides
whether the person is found (a Gaussian copula on the per-frame recall: a miss lasts for
runs of frames, yet the recall is unchanged), one moves the box (jitter that persists) and
one lets a person standing in front of a neighbour swallow it into one merged box. False
alarms come mostly from persistent clutter: places that fire again and again, switching on
and off. The profiles are calibrated against the detector-error statistics of real
sequences (:mod:`msdoas.realism`, ``bench/realism.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.signal import lfilter
from scipy.special import ndtri

from msdoas.boxes import iou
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
    false_alarms_per_frame: float  # one-frame false alarms anywhere on the ground
    duplicate_rate: float  # share of a person's detections with a second box
    score_scale: str  # "probability" (FRCNN, SDP) or "margin" (DPM's unbounded scores)
    miss_memory_s: float = 0.8  # correlation time of a person's being found
    jitter_memory_s: float = 0.5  # correlation time of a person's box error
    score_memory_share: float = 0.5  # share of the score noise that follows the hidden state
    clutter_sites: float = 3.0  # mean number of persistent clutter places per sequence
    clutter_on_s: float = 1.5  # mean time a clutter place fires before it pauses
    clutter_off_s: float = 2.0  # mean pause of a clutter place
    merge_overlap: float = 0.3  # a person's box overlapping a nearer one this much (IoU) ...
    merge_rate: float = 0.3  # ... is swallowed into the nearer one's box at this rate
    nms_iou: float = 0.6  # non-maximum suppression: a box overlapping a better one this much


PROFILES: dict[str, DetectorProfile] = {
    "DPM": DetectorProfile(
        "DPM", max_recall=0.82, visibility_half=0.55, visibility_slope=12.0,
        height_half_px=50.0, height_slope=5.0, location_noise=0.09, visible_pull=0.6,
        false_alarms_per_frame=1.6, duplicate_rate=0.06, score_scale="margin",
        miss_memory_s=0.4, jitter_memory_s=0.1, clutter_sites=6.0, clutter_on_s=2.0,
        merge_rate=0.2, nms_iou=0.5),
    "FRCNN": DetectorProfile(
        "FRCNN", max_recall=0.96, visibility_half=0.3, visibility_slope=14.0,
        height_half_px=30.0, height_slope=6.0, location_noise=0.07, visible_pull=0.45,
        false_alarms_per_frame=0.6, duplicate_rate=0.03, score_scale="probability",
        miss_memory_s=0.3, jitter_memory_s=0.1, score_memory_share=0.3, clutter_sites=5.0,
        clutter_on_s=4.0, merge_rate=0.1, nms_iou=0.5),
    "SDP": DetectorProfile(
        "SDP", max_recall=0.98, visibility_half=0.22, visibility_slope=14.0,
        height_half_px=24.0, height_slope=6.0, location_noise=0.06, visible_pull=0.35,
        false_alarms_per_frame=0.4, duplicate_rate=0.02, score_scale="probability",
        miss_memory_s=0.3, jitter_memory_s=0.1, clutter_sites=3.0, clutter_on_s=3.0,
        merge_rate=0.12, nms_iou=0.5),
}

BOX_COLUMNS = ["frame", "cx", "cy", "w", "h", "q"]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _memory(seconds: float, fps: float) -> float:
    """Per-frame correlation of a hidden state with correlation time ``seconds``."""
    return float(np.exp(-1.0 / max(seconds * fps, 1e-6)))


def hidden_states(ids: np.ndarray, rho: float, rng: np.random.Generator,
                  dims: int = 1) -> np.ndarray:
    """A stationary N(0, 1) AR(1) process per identity over its rows (rows of one identity
    in frame order), ``dims`` independent ones: shape (len(ids), dims)."""
    out = np.empty((len(ids), dims))
    innovation = rng.normal(size=(len(ids), dims))
    gain = np.sqrt(1 - rho ** 2)
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    for start, stop in zip(starts, np.r_[starts[1:], len(ids)]):
        e = innovation[start:stop].copy()
        e[1:] *= gain  # the first row is drawn from the stationary law itself
        first = e[:1]
        state = lfilter([1.0], [1.0, -rho], e[1:], axis=0, zi=rho * first[None, 0])[0] \
            if stop - start > 1 else np.zeros((0, dims))
        out[start:stop] = np.vstack([first, state])
    return out


def _recall(profile: DetectorProfile, visibility: np.ndarray, visible_h: np.ndarray
            ) -> np.ndarray:
    return profile.max_recall \
        * _sigmoid(profile.visibility_slope * (visibility - profile.visibility_half)) \
        * _sigmoid(profile.height_slope * (np.log(visible_h) - np.log(profile.height_half_px)))


def _merge_into_front(full: np.ndarray, foot: np.ndarray, frames: np.ndarray,
                      found: np.ndarray, merging: np.ndarray, profile: DetectorProfile
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of people swallowed by a nearer neighbour: (rows dropped, union boxes per row).

    Within a frame, a person whose box overlaps a nearer (lower-footed), found person's box
    at IoU >= ``merge_overlap`` and whose merge state is on disappears into that person's
    box, which grows to cover both (far people first, so a chain grows the front box by the
    whole chain)."""
    dropped = np.zeros(len(full), bool)
    union = full.copy()
    for rows in pd.Series(np.arange(len(full))).groupby(frames).indices.values():
        if len(rows) < 2:
            continue
        xywh = np.c_[full[rows, :2], full[rows, 2:] - full[rows, :2] + 1]
        overlap = iou(xywh, xywh)
        np.fill_diagonal(overlap, 0)
        for k in np.argsort(foot[rows]):  # far people first
            front = np.flatnonzero((overlap[k] >= profile.merge_overlap)
                                   & (foot[rows] > foot[rows[k]]) & found[rows]
                                   & ~dropped[rows])
            if not merging[rows[k]] or dropped[rows[k]] or not len(front):
                continue
            target = rows[front[np.argmax(overlap[k, front])]]
            dropped[rows[k]] = True
            union[target, :2] = np.minimum(union[target, :2], union[rows[k], :2])
            union[target, 2:] = np.maximum(union[target, 2:], union[rows[k], 2:])
    return dropped, union


def _person_boxes(objects: pd.DataFrame, fps: float, profile: DetectorProfile,
                  rng: np.random.Generator) -> tuple[pd.DataFrame, np.ndarray]:
    """The detections of the people: (boxes as BOX_COLUMNS, their persistent duplicate
    state)."""
    seen = objects[objects["visibility"] > 0].sort_values(["id", "frame"], kind="stable")
    ids = seen["id"].to_numpy()
    full = seen[["left", "top", "right", "bottom"]].to_numpy(np.float64)
    vis = seen[["vis_left", "vis_top", "vis_right", "vis_bottom"]].to_numpy(np.float64)
    p = _recall(profile, seen["visibility"].to_numpy(np.float64), vis[:, 3] - vis[:, 1] + 1)
    found, merge_state, duplicate = hidden_states(
        ids, _memory(profile.miss_memory_s, fps), rng, dims=3).T
    hit = found < ndtri(p)
    pull = profile.visible_pull
    box = (1 - pull) * full + pull * vis
    dropped, merged = _merge_into_front(
        box, box[:, 3], seen["frame"].to_numpy(), hit,
        hit & (merge_state < ndtri(profile.merge_rate)), profile)
    hit &= ~dropped
    box = merged
    bh = np.maximum(box[:, 3] - box[:, 1] + 1, 2)
    noise = hidden_states(ids, _memory(profile.jitter_memory_s, fps), rng, dims=4) \
        * profile.location_noise * bh[:, None]
    share = profile.score_memory_share
    quality = np.log(p / (1 - p)) + 0.9 * (np.sqrt(share) * (ndtri(p) - found)
                                           + np.sqrt(1 - share) * rng.normal(size=len(p)))
    boxes = pd.DataFrame({
        "frame": seen["frame"].to_numpy(),
        "cx": (box[:, 0] + box[:, 2]) / 2 + noise[:, 0] * 0.5,
        "cy": (box[:, 1] + box[:, 3]) / 2 + noise[:, 1],
        "w": (box[:, 2] - box[:, 0] + 1) * np.exp(noise[:, 2] / bh * 1.5),
        "h": bh * np.exp(noise[:, 3] / bh), "q": quality})
    return boxes[hit], (duplicate < ndtri(profile.duplicate_rate))[hit]


def _duplicates(people: pd.DataFrame, duplicated: np.ndarray, rng: np.random.Generator
                ) -> pd.DataFrame:
    """A second, shifted and rescaled box on the same person, scored lower."""
    dup = people[duplicated]
    n = len(dup)
    s = rng.uniform(0.8, 1.2, size=n)
    return pd.DataFrame({
        "frame": dup["frame"].to_numpy(),
        "cx": dup["cx"].to_numpy() + rng.normal(0, 0.08, n) * dup["h"].to_numpy(),
        "cy": dup["cy"].to_numpy() + rng.normal(0, 0.08, n) * dup["h"].to_numpy(),
        "w": dup["w"].to_numpy() * s, "h": dup["h"].to_numpy() * s,
        "q": dup["q"].to_numpy() - rng.uniform(0.5, 2.5, n)})


def _ground_boxes(camera: Camera, n: int, rng: np.random.Generator) -> pd.DataFrame:
    """``n`` person-sized boxes standing on the ground anywhere in view (frame 0)."""
    low = max(camera.horizon + 0.05 * camera.height, 0.1 * camera.height)
    foot = rng.uniform(low, camera.height * 1.02, size=n)
    fh = camera.person_height_at_row(foot) * rng.uniform(0.5, 1.3, size=n)
    return pd.DataFrame({"frame": np.zeros(n, np.int64),
                         "cx": rng.uniform(0, camera.width, size=n), "cy": foot - fh / 2,
                         "w": fh * rng.uniform(0.3, 0.5, size=n), "h": fh,
                         "q": rng.normal(-2.0, 1.2, size=n)})


def _clutter(camera: Camera, n_frames: int, fps: float, profile: DetectorProfile,
             rng: np.random.Generator) -> pd.DataFrame:
    """Persistent false alarms: fixed places in the scene (they move with a pan) that fire
    while their on/off Markov state is on, with a score of their own."""
    sites = _ground_boxes(camera, int(rng.poisson(profile.clutter_sites)), rng)
    p_off = 1 - _memory(profile.clutter_on_s, fps)
    p_on = 1 - _memory(profile.clutter_off_s, fps)
    rows = []
    for site in sites.itertuples():
        on = rng.random() < p_on / (p_on + p_off)
        for t in range(n_frames):
            on = rng.random() >= (p_off if on else 1 - p_on)
            if on:
                rows.append((t + 1, site.cx - camera.pan_px[t] + camera.pan_px[0]
                             + rng.normal(0, 0.02) * site.h, site.cy + rng.normal(0, 0.02)
                             * site.h, site.w, site.h, site.q + rng.normal(0, 0.5)))
    table = pd.DataFrame(np.asarray(rows, np.float64).reshape(-1, len(BOX_COLUMNS)),
                         columns=BOX_COLUMNS)
    return table.astype({"frame": np.int64})


def _one_frame_false_alarms(camera: Camera, n_frames: int, profile: DetectorProfile,
                            rng: np.random.Generator) -> pd.DataFrame:
    counts = rng.poisson(profile.false_alarms_per_frame, size=n_frames)
    alarms = _ground_boxes(camera, int(counts.sum()), rng)
    return alarms.assign(frame=np.repeat(np.arange(1, n_frames + 1), counts))


def suppress(boxes: np.ndarray, scores: np.ndarray, frames: np.ndarray, threshold: float
             ) -> np.ndarray:
    """Greedy per-frame non-maximum suppression of xywh boxes: the rows kept."""
    keep = np.ones(len(boxes), bool)
    for rows in pd.Series(np.arange(len(boxes))).groupby(frames).indices.values():
        rows = rows[np.argsort(-scores[rows], kind="stable")]
        overlap = iou(boxes[rows], boxes[rows])
        for k in range(len(rows)):
            if keep[rows[k]]:
                later = np.flatnonzero(overlap[k, k + 1:] > threshold) + k + 1
                keep[rows[later]] = False
    return keep


def detect(objects: pd.DataFrame, camera: Camera, n_frames: int, profile: DetectorProfile,
           rng: np.random.Generator, fps: float) -> pd.DataFrame:
    """Simulate one detector on the per-frame object table.

    ``objects`` has one row per person-like object and frame: frame, id, left, top, right,
    bottom (full silhouette, 0-based inclusive pixels), vis_left .. vis_bottom (visible
    pixels, NaN if none) and visibility. Returns ``DET_COLUMNS`` with 1-based MOT boxes.
    """
    people, duplicated = _person_boxes(objects, fps, profile, rng)
    det = pd.concat([people, _duplicates(people, duplicated, rng),
                     _clutter(camera, n_frames, fps, profile, rng),
                     _one_frame_false_alarms(camera, n_frames, profile, rng)],
                    ignore_index=True)
    # Clip to the image (detectors report boxes inside it), drop slivers.
    width, height = camera.width, camera.height
    x0 = np.clip(det["cx"] - det["w"] / 2, 0, width - 1)
    x1 = np.clip(det["cx"] + det["w"] / 2, 0, width - 1)
    y0 = np.clip(det["cy"] - det["h"] / 2, 0, height - 1)
    y1 = np.clip(det["cy"] + det["h"] / 2, 0, height - 1)
    keep = ((x1 - x0) >= 3) & ((y1 - y0) >= 6)
    q = det["q"].to_numpy()
    keep &= suppress(np.c_[x0, y0, x1 - x0 + 1, y1 - y0 + 1], q, det["frame"].to_numpy(),
                     profile.nms_iou)
    score = _sigmoid(q) if profile.score_scale == "probability" else 0.6 * q + 0.3
    out = pd.DataFrame({"frame": det["frame"].astype(np.int32), "x": x0 + 1, "y": y0 + 1,
                        "w": x1 - x0 + 1, "h": y1 - y0 + 1, "score": score})[keep.to_numpy()]
    return out.sort_values(["frame", "x"], kind="stable").reset_index(drop=True)
