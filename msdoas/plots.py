"""Pictures a person looks at: preview sheets of frames with gt boxes and identities."""

from __future__ import annotations

import colorsys
from pathlib import Path

import cv2
import numpy as np

from msdoas.atomic import write_bytes_atomic
from msdoas.errors import MotFormatError
from msdoas.mot.sequences import Sequence, load_sequence


def identity_colour(ident: int) -> tuple[int, int, int]:
    """A stable, well-spread BGR colour per identity (golden-ratio hue walk)."""
    hue = (ident * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 1.0)
    return int(b * 255), int(g * 255), int(r * 255)


def draw_boxes(image: np.ndarray, rows: list[tuple[int, float, float, float, float, str, bool]]
               ) -> np.ndarray:
    """Draw (id, x, y, w, h, label, dashed) boxes in MOT 1-based pixel coordinates."""
    out = image.copy()
    thickness = max(1, image.shape[0] // 360)
    for ident, x, y, w, h, label, ignored in rows:
        colour = (160, 160, 160) if ignored else identity_colour(ident)
        p0 = (int(round(x - 1)), int(round(y - 1)))
        p1 = (int(round(x - 1 + w)), int(round(y - 1 + h)))
        cv2.rectangle(out, p0, p1, colour, 1 if ignored else thickness)
        cv2.putText(out, label, (p0[0], max(10, p0[1] - 3)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35 * thickness + 0.1, colour, 1, cv2.LINE_AA)
    return out


def _gt_boxes(seq: Sequence):
    """Per frame: gt boxes labelled with their id (and class where not evaluated)."""
    gt = seq.read_gt()

    def rows(frame: int):
        boxes = gt[gt["frame"] == frame]
        return [(int(i), x, y, w, h, f"{i}" if c else f"{i} c{k}", not c)
                for i, x, y, w, h, c, k in zip(boxes["id"], boxes["x"], boxes["y"], boxes["w"],
                                               boxes["h"], boxes["consider"], boxes["class"])]
    return rows


def _det_boxes(seq: Sequence):
    """Per frame: the detections, labelled with their score, in one colour each."""
    det = seq.read_det()

    def rows(frame: int):
        boxes = det[det["frame"] == frame]
        return [(k + 1, x, y, w, h, f"{s:.2f}", False)
                for k, (x, y, w, h, s) in enumerate(zip(boxes["x"], boxes["y"], boxes["w"],
                                                        boxes["h"], boxes["score"]))]
    return rows


def render_preview(sequence_dir: str | Path, out_path: str | Path, frames: int = 4,
                   max_width: int = 1920) -> Path:
    """A grid of ``frames`` evenly spaced frames with gt boxes (grey: not evaluated), or,
    for a sequence without gt (a MOT17 test sequence), its detections with their scores."""
    seq = load_sequence(sequence_dir)
    boxes_of = _gt_boxes(seq) if seq.has_gt else _det_boxes(seq)
    picks = np.unique(np.linspace(1, seq.info.seq_length, frames).round().astype(int))
    tiles = []
    for frame in picks:
        path = seq.image_path(int(frame))
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise MotFormatError(path, None, "image missing or unreadable",
                                 "restore the frame image")
        tile = draw_boxes(image, boxes_of(int(frame)))
        label = f"{seq.name} frame {frame}" + ("" if seq.has_gt else " (detections, no gt)")
        cv2.putText(tile, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                    (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    columns = 2 if len(tiles) > 1 else 1
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)])
    if grid.shape[1] > max_width:
        scale = max_width / grid.shape[1]
        grid = cv2.resize(grid, (max_width, int(grid.shape[0] * scale)),
                          interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", grid, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding of the preview failed")
    write_bytes_atomic(out_path, encoded.tobytes())
    return Path(out_path)


def roc_figure(curves: dict[str, "object"], title: str, out_path: str | Path,
               zoom: tuple[float, float] = (0.2, 0.8)) -> Path:
    """Two panels: the ROC curves (a) and a zoom on the top-left corner (b), as in Figs. 3-4.

    ``curves`` maps a label to a ROC table (msdoas.evaluation.roc_table); dashed labels
    starting with "SS-DoAS" mark the single-shot baseline.
    """
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    for label, table in curves.items():
        exact = table[~table["grid"]].sort_values(["fpr", "tpr"])
        style = "--" if label.startswith("SS-DoAS") else "-"
        auc = float(table["auc"].iloc[0])
        for ax in axes:
            ax.plot(exact["fpr"], exact["tpr"], style, lw=1.4, label=f"{label} (AUC {auc:.3f})")
    axes[0].plot([0, 1], [0, 1], ":", color="grey", lw=0.8)
    axes[0].set(xlim=(0, 1), ylim=(0, 1.01), title=f"(a) {title}")
    axes[1].set(xlim=(0, zoom[0]), ylim=(zoom[1], 1.005), title="(b) zoomed")
    for ax in axes:
        ax.set(xlabel="false positive rate", ylabel="true positive rate")
        ax.grid(alpha=0.3)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(out_path, buffer.getvalue())
    return Path(out_path)


def tracking_video(sequence_dir: str | Path, results, out_path: str | Path,
                   frames: int = 150, max_width: int = 960, first: int = 1) -> Path:
    """An MP4 of ``frames`` frames from ``first`` on, with each track's box and id in its
    colour."""
    import os
    import tempfile

    seq = load_sequence(sequence_dir)
    last = min(first + frames - 1, seq.info.seq_length)
    scale = min(1.0, max_width / seq.info.im_width)
    size = (int(seq.info.im_width * scale), int(seq.info.im_height * scale))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out_path.stem}.tmp-", suffix=".mp4",
                               dir=out_path.parent)
    os.close(fd)
    try:
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"),
                                 float(seq.info.frame_rate), size)
        if not writer.isOpened():
            raise RuntimeError("OpenCV cannot write MP4 (mp4v) here")
        by_frame = results.groupby("frame").indices
        for frame in range(first, last + 1):
            image = cv2.imread(str(seq.image_path(frame)), cv2.IMREAD_COLOR)
            if image is None:
                raise MotFormatError(seq.image_path(frame), None,
                                     "image missing or unreadable", "restore the frame")
            rows = results.iloc[by_frame.get(frame, [])]
            boxes = [(int(i), x, y, w, h, str(int(i)), False)
                     for i, x, y, w, h in zip(rows["id"], rows["x"], rows["y"], rows["w"],
                                              rows["h"])]
            image = draw_boxes(image, boxes)
            cv2.putText(image, f"{seq.name} {frame}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                        (255, 255, 255), 2, cv2.LINE_AA)
            writer.write(cv2.resize(image, size, interpolation=cv2.INTER_AREA))
        writer.release()
        os.chmod(tmp, 0o644)
        os.replace(tmp, out_path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out_path
