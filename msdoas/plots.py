"""Pictures a person looks at: preview sheets of frames with gt boxes and identities."""

from __future__ import annotations

import colorsys
from pathlib import Path

import cv2
import numpy as np

from msdoas import mot
from msdoas.atomic import write_bytes_atomic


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


def render_preview(sequence_dir: str | Path, out_path: str | Path, frames: int = 4,
                   max_width: int = 1920) -> Path:
    """A grid of ``frames`` evenly spaced frames with gt boxes (grey: not evaluated)."""
    seq = mot.load_sequence(sequence_dir)
    gt = seq.read_gt()
    picks = np.unique(np.linspace(1, seq.info.seq_length, frames).round().astype(int))
    tiles = []
    for frame in picks:
        path = seq.image_path(int(frame))
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise mot.MotFormatError(path, None, "image missing or unreadable",
                                     "restore the frame image")
        boxes = gt[gt["frame"] == frame]
        rows = [(int(i), x, y, w, h, f"{i}" if c else f"{i} c{k}", not c)
                for i, x, y, w, h, c, k in zip(boxes["id"], boxes["x"], boxes["y"], boxes["w"],
                                               boxes["h"], boxes["consider"], boxes["class"])]
        tile = draw_boxes(image, rows)
        cv2.putText(tile, f"{seq.name} frame {frame}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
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
