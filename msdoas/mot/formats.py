"""MOTChallenge file formats: strict readers and writers.

Every reader either returns the file's values or raises :class:`MotFormatError` naming the
file, the line and the fix; nothing else escapes. The formats are those of motchallenge.net:

* ``seqinfo.ini``: ``[Sequence]`` with name, imDir, frameRate, seqLength, imWidth, imHeight,
  imExt.
* ``gt/gt.txt``: MOT17/MOT20, 9 columns ``frame,id,x,y,w,h,consider,class,visibility``; or
  MOT15, 10 columns ``frame,id,x,y,w,h,flag,wx,wy,wz`` (read as class 1 = pedestrian,
  visibility 1, consider = flag != 0).
* ``det/det.txt``: 7 (``frame,-1,x,y,w,h,score``) or 10 columns (three more -1).
* tracker results: 10 columns ``frame,id,x,y,w,h,score,-1,-1,-1`` (9 are accepted too).

Boxes are ``x, y`` (top-left, pixels, 1-based as in the files) and ``w, h``.
"""

from __future__ import annotations

import configparser
from collections.abc import Iterable, Sequence as SequenceType
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from msdoas.atomic import atomic_path, write_text_atomic
from msdoas.errors import MotFormatError

GT_COLUMNS = ["frame", "id", "x", "y", "w", "h", "consider", "class", "visibility"]
DET_COLUMNS = ["frame", "x", "y", "w", "h", "score"]
RESULT_COLUMNS = ["frame", "id", "x", "y", "w", "h", "score"]
INT32_MAX = 2**31 - 1  # frames and ids are stored as int32, classes as int16
INT16_MAX = 2**15 - 1

#: MOT17 classes (gt column 8).
PEDESTRIAN = 1
PERSON_ON_VEHICLE = 2
STATIC_PERSON = 7
DISTRACTOR = 8
REFLECTION = 12

_SEQINFO_KEYS = ("name", "imDir", "frameRate", "seqLength", "imWidth", "imHeight", "imExt")


# --------------------------------------------------------------------------- seqinfo.ini


@dataclass(frozen=True)
class SeqInfo:
    """The ``[Sequence]`` section of a ``seqinfo.ini``."""

    name: str
    im_dir: str
    frame_rate: float
    seq_length: int
    im_width: int
    im_height: int
    im_ext: str


def _line_of_key(text: str, key: str, section: str = "Sequence") -> int | None:
    """Line of ``key`` inside ``[section]`` (the last one, as configparser keeps it)."""
    found, inside = None, False
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip().lstrip("\ufeff")
        if stripped.startswith("[") and stripped.endswith("]"):
            inside = stripped[1:-1].strip() == section
        elif inside and stripped.split("=", 1)[0].strip().lower() == key.lower():
            found = number
    return found


def read_seqinfo(path: str | Path) -> SeqInfo:
    path = Path(path)
    text = _read_text(path)
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # keep camelCase keys
    try:
        parser.read_string(text, source=str(path))
    except configparser.Error as exc:
        line = getattr(exc, "lineno", None)
        raise MotFormatError(path, line, f"not a valid ini file ({exc.__class__.__name__})",
                             "write a '[Sequence]' header followed by key=value lines") from None
    if not parser.has_section("Sequence"):
        raise MotFormatError(path, None, "no [Sequence] section",
                             "start the file with a '[Sequence]' line")
    section = {k.lower(): v.strip() for k, v in parser.items("Sequence")}
    for key in _SEQINFO_KEYS:
        if key.lower() not in section or section[key.lower()] == "":
            raise MotFormatError(path, None, f"missing key '{key}' in [Sequence]",
                                 f"add a line '{key}=...' (keys needed: {', '.join(_SEQINFO_KEYS)})")

    def number(key: str, kind: type, minimum: float) -> float:
        raw = section[key.lower()]
        try:
            # Integers exactly (float() would round 2**53 + 1), "25.0" as well.
            value = int(raw) if kind is int and raw.lstrip("+-").isdigit() else float(raw)
        except ValueError:
            value = float("nan")
        if kind is int and isinstance(value, int):
            if value < minimum or value > INT32_MAX:
                what = f"a positive integer up to {INT32_MAX}"
                raise MotFormatError(path, _line_of_key(text, key), f"{key}={raw!r} is not "
                                     f"{what}", f"set {key} to {what}")
            return value
        if not np.isfinite(value) or value < minimum or (kind is int and (
                value != int(value) or value > INT32_MAX)):
            what = "a positive integer" if kind is int else "a positive number"
            raise MotFormatError(path, _line_of_key(text, key), f"{key}={raw!r} is not {what}",
                                 f"set {key} to {what}")
        return kind(value)

    return SeqInfo(
        name=section["name"],
        im_dir=section["imdir"],
        frame_rate=number("frameRate", float, 1e-9),
        seq_length=number("seqLength", int, 1),
        im_width=number("imWidth", int, 1),
        im_height=number("imHeight", int, 1),
        im_ext=section["imext"] if section["imext"].startswith(".") else "." + section["imext"],
    )


def write_seqinfo(path: str | Path, info: SeqInfo) -> None:
    rate = int(info.frame_rate) if float(info.frame_rate).is_integer() else info.frame_rate
    write_text_atomic(path, "[Sequence]\n"
                      f"name={info.name}\nimDir={info.im_dir}\nframeRate={rate}\n"
                      f"seqLength={info.seq_length}\nimWidth={info.im_width}\n"
                      f"imHeight={info.im_height}\nimExt={info.im_ext}\n\n")


# --------------------------------------------------------------------------- numeric tables


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MotFormatError(path, None, "file not found",
                             "check the path, or regenerate the sequence") from None
    except IsADirectoryError:
        raise MotFormatError(path, None, "is a directory, not a file", "point to the file") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise MotFormatError(path, line, "not UTF-8 text", "save the file as plain text") from None


def _parse_table(path: Path, allowed: SequenceType[int], names: SequenceType[str] | None,
                 allow_empty: bool) -> tuple[np.ndarray, np.ndarray]:
    """Comma-separated numbers -> (values n x c float64, 1-based line numbers).

    Tolerated: a UTF-8 BOM, CRLF line ends, blank lines, spaces around fields and one
    trailing comma. Everything else that is not a finite number is an error.
    """
    text = _read_text(path)
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    width = None
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.endswith(","):
            line = line[:-1]
        fields = [f.strip() for f in line.split(",")]
        if width is None:
            if len(fields) not in allowed:
                raise MotFormatError(path, number, f"{len(fields)} columns",
                                     f"write {' or '.join(map(str, allowed))} comma-separated "
                                     "columns per line")
            width = len(fields)
        elif len(fields) != width:
            raise MotFormatError(path, number,
                                 f"{len(fields)} columns where the first line has {width}",
                                 f"give every line {width} comma-separated columns")
        rows.append(fields)
        line_numbers.append(number)
    if not rows:
        if allow_empty:
            return np.zeros((0, max(allowed))), np.zeros(0, dtype=np.int64)
        raise MotFormatError(path, None, "empty file: no data lines",
                             "write one comma-separated line per box")
    try:
        values = np.array(rows, dtype=np.float64)
    except ValueError:
        values = None
        for fields, number in zip(rows, line_numbers):
            for col, field in enumerate(fields):
                try:
                    float(field)
                except ValueError:
                    raise MotFormatError(path, number,
                                         f"column {col + 1}{_col_name(names, col)} is "
                                         f"{field!r}, not a number",
                                         "write a plain decimal number") from None
        raise AssertionError("unreachable")  # pragma: no cover
    finite = np.isfinite(values)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise MotFormatError(path, int(line_numbers[row]),
                             f"column {col + 1}{_col_name(names, col)} is {rows[row][col]!r}",
                             "replace NaN/inf with a finite number or drop the line")
    return values, np.asarray(line_numbers, dtype=np.int64)


def _col_name(names: SequenceType[str] | None, col: int) -> str:
    return f" ({names[col]})" if names is not None and col < len(names) else ""


def _fail_first(bad: np.ndarray, lines: np.ndarray, path: Path, problem: str, fix: str,
                values: np.ndarray | None = None) -> None:
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        detail = f" (value {values[row]:g})" if values is not None else ""
        raise MotFormatError(path, int(lines[row]), problem + detail, fix)


def _check_common(path: Path, values: np.ndarray, lines: np.ndarray, frame_col: int,
                  box_cols: slice, seq_length: int | None,
                  image_size: tuple[int, int] | None) -> None:
    frames = values[:, frame_col]
    _fail_first(frames != np.round(frames), lines, path, "frame is not an integer",
                "write whole frame numbers", frames)
    _fail_first(frames < 1, lines, path, "frame is below 1",
                "number frames from 1 as MOTChallenge does", frames)
    _fail_first(frames > INT32_MAX, lines, path, f"frame is above {INT32_MAX}",
                "write the frame number of the sequence", frames)
    if seq_length is not None:
        _fail_first(frames > seq_length, lines, path,
                    f"frame is beyond seqLength={seq_length}",
                    "drop the line or correct seqLength in seqinfo.ini", frames)
    x, y, w, h = values[:, box_cols].T
    _fail_first(w <= 0, lines, path, "box width w <= 0", "give every box a positive width", w)
    _fail_first(h <= 0, lines, path, "box height h <= 0", "give every box a positive height", h)
    if image_size is not None:
        width, height = image_size
        outside = (x + w < 1) | (y + h < 1) | (x > width) | (y > height)  # 1-based pixels
        _fail_first(outside, lines, path,
                    f"box lies entirely outside the {width}x{height} image",
                    "drop the line or fix x, y (top-left corner, pixels)")


def _check_integer(path: Path, column: np.ndarray, lines: np.ndarray, name: str,
                   minimum: float, maximum: int = INT32_MAX) -> None:
    _fail_first(column != np.round(column), lines, path, f"{name} is not an integer",
                f"write whole numbers for {name}", column)
    _fail_first(column < minimum, lines, path, f"{name} is below {minimum:g}",
                f"write {name} >= {minimum:g}", column)
    _fail_first(column > maximum, lines, path, f"{name} is above {maximum}",
                f"write {name} <= {maximum}", column)


def _check_unique(path: Path, frames: np.ndarray, ids: np.ndarray, lines: np.ndarray) -> None:
    key = pd.Series(list(zip(frames.astype(np.int64), ids.astype(np.int64))))
    duplicated = key.duplicated().to_numpy()
    if duplicated.any():
        row = int(np.flatnonzero(duplicated)[0])
        frame, ident = key[row]
        first = int(lines[int(np.flatnonzero((key == key[row]).to_numpy())[0])])
        raise MotFormatError(path, int(lines[row]),
                             f"identity {ident} appears twice in frame {frame} (first on line "
                             f"{first})", "keep one box per identity and frame")


def read_gt(path: str | Path, seq_length: int | None = None,
            image_size: tuple[int, int] | None = None) -> pd.DataFrame:
    """Read a gt.txt (MOT17/MOT20 9 columns, MOT15 10 columns) into ``GT_COLUMNS``."""
    path = Path(path)
    names9 = GT_COLUMNS
    values, lines = _parse_table(path, (9, 10), names9, allow_empty=False)
    if values.shape[1] == 10:  # MOT15: frame,id,x,y,w,h,flag,wx,wy,wz
        consider = (values[:, 6] != 0).astype(np.float64)
        values = np.column_stack([values[:, :6], consider, np.full(len(values), PEDESTRIAN),
                                  np.ones(len(values))])
    _check_common(path, values, lines, 0, slice(2, 6), seq_length, image_size)
    _check_integer(path, values[:, 1], lines, "id", 1)
    _check_integer(path, values[:, 7], lines, "class", 1, INT16_MAX)
    consider = values[:, 6]
    _fail_first((consider != 0) & (consider != 1), lines, path, "consider flag is not 0 or 1",
                "write 1 (evaluate) or 0 (ignore) in column 7", consider)
    visibility = values[:, 8]
    _fail_first((visibility < 0) | (visibility > 1), lines, path,
                "visibility is outside [0, 1]", "write the visible fraction, 0..1, in column 9",
                visibility)
    _check_unique(path, values[:, 0], values[:, 1], lines)
    return pd.DataFrame({
        "frame": values[:, 0].astype(np.int32),
        "id": values[:, 1].astype(np.int32),
        "x": values[:, 2], "y": values[:, 3], "w": values[:, 4], "h": values[:, 5],
        "consider": values[:, 6].astype(np.int8),
        "class": values[:, 7].astype(np.int16),
        "visibility": values[:, 8].astype(np.float32),
    })


def read_det(path: str | Path, seq_length: int | None = None,
             image_size: tuple[int, int] | None = None) -> pd.DataFrame:
    """Read a det.txt (7 or 10 columns) into ``DET_COLUMNS``; an empty file has no boxes."""
    path = Path(path)
    values, lines = _parse_table(path, (7, 10), ["frame", "id", "x", "y", "w", "h", "score"],
                                 allow_empty=True)
    _check_common(path, values, lines, 0, slice(2, 6), seq_length, image_size)
    return pd.DataFrame({
        "frame": values[:, 0].astype(np.int32),
        "x": values[:, 2], "y": values[:, 3], "w": values[:, 4], "h": values[:, 5],
        "score": values[:, 6],
    })


def read_results(path: str | Path, seq_length: int | None = None,
                 image_size: tuple[int, int] | None = None) -> pd.DataFrame:
    """Read tracker output (10 or 9 columns) into ``RESULT_COLUMNS``; it may be empty."""
    path = Path(path)
    values, lines = _parse_table(path, (10, 9), ["frame", "id", "x", "y", "w", "h", "score"],
                                 allow_empty=True)
    _check_common(path, values, lines, 0, slice(2, 6), seq_length, image_size)
    _check_integer(path, values[:, 1], lines, "id", 0)
    _check_unique(path, values[:, 0], values[:, 1], lines)
    return pd.DataFrame({
        "frame": values[:, 0].astype(np.int32),
        "id": values[:, 1].astype(np.int32),
        "x": values[:, 2], "y": values[:, 3], "w": values[:, 4], "h": values[:, 5],
        "score": values[:, 6],
    })


def _write_table(path: str | Path, columns: Iterable[np.ndarray], formats: list[str]) -> None:
    matrix = np.column_stack(list(columns)) if formats else np.zeros((0, 0))
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            if len(matrix):
                np.savetxt(handle, matrix, fmt=formats, delimiter=",")


def _require(df: pd.DataFrame, columns: list[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what} table lacks columns {missing}")


def write_gt(path: str | Path, gt: pd.DataFrame) -> None:
    """Write MOT17 9-column gt, sorted by identity then frame as MOTChallenge ships it."""
    _require(gt, GT_COLUMNS, "gt")
    gt = gt.sort_values(["id", "frame"], kind="stable")
    _write_table(path, [gt[c].to_numpy(np.float64) for c in GT_COLUMNS],
                 ["%d", "%d", "%.2f", "%.2f", "%.2f", "%.2f", "%d", "%d", "%.5f"])


def write_det(path: str | Path, det: pd.DataFrame) -> None:
    """Write MOT17 10-column public detections, sorted by frame."""
    _require(det, DET_COLUMNS, "det")
    det = det.sort_values(["frame"], kind="stable")
    n = len(det)
    minus = np.full(n, -1.0)
    _write_table(path, [det["frame"].to_numpy(np.float64), minus,
                        *(det[c].to_numpy(np.float64) for c in ("x", "y", "w", "h", "score")),
                        minus, minus, minus],
                 ["%d", "%d", "%.2f", "%.2f", "%.2f", "%.2f", "%.4f", "%d", "%d", "%d"])


def write_results(path: str | Path, results: pd.DataFrame) -> None:
    """Write MOTChallenge tracker output (10 columns), sorted by frame then identity."""
    _require(results, RESULT_COLUMNS, "results")
    results = results.sort_values(["frame", "id"], kind="stable")
    minus = np.full(len(results), -1.0)
    _write_table(path, [*(results[c].to_numpy(np.float64) for c in RESULT_COLUMNS),
                        minus, minus, minus],
                 ["%d", "%d", "%.2f", "%.2f", "%.2f", "%.2f", "%.4f", "%d", "%d", "%d"])
