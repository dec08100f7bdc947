"""Fuzz the MOTChallenge readers: whatever a gt, det, results or seqinfo file holds, the reader
returns the file's values or raises MotFormatError naming the file and the line; nothing else
escapes (the contract of msdoas.mot.formats's module docstring).

Each property runs a fixed number of derandomized examples, so every CI run tries the same
cases, and its test fails if fewer ran. The values a reader returns are checked against the
generated values (valid files) or against a slow re-reading of the documented rules (anything
else), so a value silently read wrong fails as surely as a stray exception.

The properties: valid tables in every tolerated spelling; valid tables after one corruption
(rejected at the corrupted line where the format forbids it); arbitrary bytes and token soup
given to all four readers; seqinfo.ini after one corruption; whole numbers of any size in the
integer columns and seqinfo sizes. Each property is a @given function that its test calls.
"""

from __future__ import annotations

import math
import string
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from msdoas.errors import MotFormatError
from msdoas.mot.formats import (DET_COLUMNS, GT_COLUMNS, PEDESTRIAN, RESULT_COLUMNS, SeqInfo,
                                read_det, read_gt, read_results, read_seqinfo)

T = TypeVar("T")
Kind = Literal["gt", "det", "results"]
#: accept: must parse; reject: must raise (naming the expected line); either: both are fine.
Verdict = Literal["accept", "reject", "either"]

READERS: dict[Kind, Callable[..., pd.DataFrame]] = {
    "gt": read_gt, "det": read_det, "results": read_results}
#: The column counts each file kind may have, and the file column of each output column
#: (MOT15 gt replaces the last three, see _expected_columns).
WIDTHS: dict[Kind, tuple[int, ...]] = {"gt": (9, 10), "det": (7, 10), "results": (10, 9)}
COLUMNS: dict[Kind, list[str]] = {
    "gt": GT_COLUMNS, "det": DET_COLUMNS, "results": RESULT_COLUMNS}
SOURCES: dict[Kind, list[int]] = {
    "gt": list(range(9)), "det": [0, 2, 3, 4, 5, 6], "results": list(range(7))}
INTEGER_COLUMNS = frozenset({"frame", "id", "consider", "class"})
SEQINFO_KEYS = ("name", "imDir", "frameRate", "seqLength", "imWidth", "imHeight", "imExt")
SEQINFO_FIELDS = {"frameRate": "frame_rate", "seqLength": "seq_length", "imWidth": "im_width",
                  "imHeight": "im_height"}
MAX_ROWS = 8
BOM = "\ufeff"

FUZZ = settings(deadline=None, derandomize=True, database=None)
EXAMPLES = {"valid_tables": 200, "corrupted_tables": 600, "arbitrary_files": 300,
            "seqinfo_files": 50, "whole_numbers": 100, "seqinfo_whole_numbers": 100}
#: Examples each property ran, counted by the property itself.
CASES: Counter[str] = Counter()


# --------------------------------------------------------------------------- shared checks


def _outcome(reader: Callable[..., T], path: Path, **kwargs: object) -> T | MotFormatError:
    """The reader's value or its MotFormatError; any other exception fails the test."""
    try:
        return reader(path, **kwargs)
    except MotFormatError as error:
        return error


def _line_count(data: bytes) -> int:
    """Lines in data, counted both ways a reader may count them (b'\\n' or str.splitlines)."""
    return max(data.count(b"\n") + 1, len(data.decode("utf-8-sig", "replace").splitlines()))


def _assert_names_file(error: MotFormatError, path: Path, data: bytes) -> None:
    """The error reads 'file:line: problem. Fix: fix', with the line inside the file."""
    message = str(error)
    assert error.path == path and error.problem and error.fix
    assert message.startswith(f"{path}:{error.line}: " if error.line is not None else f"{path}: ")
    assert message.endswith(f". Fix: {error.fix}")
    if error.line is not None:
        assert 1 <= error.line <= _line_count(data), message


def _expected_columns(kind: Kind, rows: list[list[float]]) -> dict[str, list[float]]:
    """The reader's output columns for rows of file values, per the module docstring."""
    columns = {name: [row[i] for row in rows] for name, i in zip(COLUMNS[kind], SOURCES[kind])}
    if kind == "gt" and rows and len(rows[0]) == 10:  # MOT15: flag, then world coordinates
        columns["consider"] = [float(row[6] != 0) for row in rows]
        columns["class"] = [float(PEDESTRIAN)] * len(rows)
        columns["visibility"] = [1.0] * len(rows)
    return columns


def _assert_table(frame: pd.DataFrame, kind: Kind, rows: list[list[float]]) -> None:
    """The frame holds exactly these rows: integers unwrapped, floats to rounding."""
    assert list(frame.columns) == COLUMNS[kind]
    assert len(frame) == len(rows)
    for name, want in _expected_columns(kind, rows).items():
        got = frame[name].to_numpy()
        if name in INTEGER_COLUMNS:
            assert got.dtype.kind == "i", f"{name} is {got.dtype}"
            assert [int(value) for value in got] == want, f"column {name}"
        else:  # visibility is float32
            rtol, atol = (1e-6, 1e-7) if name == "visibility" else (1e-12, 0.0)
            np.testing.assert_allclose(got.astype(np.float64), want, rtol=rtol, atol=atol,
                                       err_msg=name)


def _reference_rows(data: bytes) -> list[list[float]] | None:
    """The rows _parse_table's documented rules read from data (BOM, blank lines, spaces, one
    trailing comma tolerated), or None where a field is not a number."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None
    rows = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        try:
            rows.append([float(field.strip()) for field in line.removesuffix(",").split(",")])
        except ValueError:
            return None
    return rows


def _assert_reference(frame: pd.DataFrame, kind: Kind, data: bytes) -> None:
    """A file the reader accepted holds finite numbers, and the frame has their values."""
    rows = _reference_rows(data)
    assert rows is not None, "the reader accepted a field that is not a number"
    assert all(math.isfinite(value) for row in rows for value in row)
    _assert_table(frame, kind, rows)


def _assert_plausible(info: SeqInfo) -> None:
    """What every SeqInfo the reader returns must satisfy."""
    assert info.name and info.im_dir and info.im_ext.startswith(".")
    assert math.isfinite(info.frame_rate) and info.frame_rate > 0
    for value in (info.seq_length, info.im_width, info.im_height):
        assert isinstance(value, int) and value >= 1


def _write(folder: str, name: str, data: bytes) -> Path:
    path = Path(folder) / name
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------- valid tables


@dataclass(frozen=True)
class Table:
    """A valid table as written (fields) and as meant (values), and the reader's arguments."""

    kind: Kind
    fields: list[list[str]]
    values: list[list[float]]
    seq_length: int | None
    image_size: tuple[int, int] | None

    def read(self, path: Path) -> pd.DataFrame | MotFormatError:
        return _outcome(READERS[self.kind], path, seq_length=self.seq_length,
                        image_size=self.image_size)


def _spellings(value: float) -> st.SearchStrategy[str]:
    """How MOT files write a number: repr, and whole numbers also as 3, 3.0 or 3.000000."""
    if not value.is_integer():
        return st.just(repr(value))
    whole = int(value)
    return st.sampled_from([str(whole), f"{whole}.0", f"{whole}.000000", repr(value)])


@st.composite
def _rows(draw: st.DrawFn, kind: Kind, width: int, frame: int, ident: int,
          image: tuple[int, int]) -> list[float]:
    """One valid row; its box overlaps the image (x + w >= 2, x <= width) with w, h > 0."""
    im_width, im_height = image
    box = [draw(st.floats(-20, im_width)), draw(st.floats(-20, im_height)),
           draw(st.floats(22, 500)), draw(st.floats(22, 500))]
    if kind == "gt" and width == 9:
        tail = [draw(st.sampled_from([0, 1])), draw(st.integers(1, 12)), draw(st.floats(0, 1))]
    elif kind == "gt":  # MOT15: flag, then world coordinates, -1 when unknown
        world = st.just(-1.0) | st.floats(-1e3, 1e3)
        tail = [draw(st.sampled_from([-1, 0, 1])), draw(world), draw(world), draw(world)]
    else:
        tail = [draw(st.floats(-1e3, 1e3))] + [-1] * (width - 7)
    return [float(v) for v in (frame, -1 if kind == "det" else ident, *box, *tail)]


@st.composite
def tables(draw: st.DrawFn) -> Table:
    """A valid gt, det or results table of 1..MAX_ROWS rows, with frames within seqLength
    and (frame, id) unique where the format requires it."""
    kind = draw(st.sampled_from(list(READERS)))
    width = draw(st.sampled_from(WIDTHS[kind]))
    seq_length = draw(st.integers(1, 1000))
    image = (draw(st.integers(32, 4000)), draw(st.integers(32, 4000)))
    key = st.tuples(st.integers(1, seq_length), st.integers(0 if kind == "results" else 1, 10_000))
    keys = draw(st.lists(key, min_size=1, max_size=MAX_ROWS, unique=kind != "det"))
    values = [draw(_rows(kind, width, frame, ident, image)) for frame, ident in keys]
    fields = [[draw(_spellings(value)) for value in row] for row in values]
    return Table(kind, fields, values, seq_length if draw(st.booleans()) else None,
                 image if draw(st.booleans()) else None)


@dataclass(frozen=True)
class Style:
    """The variations _parse_table documents as tolerated: a BOM, CRLF, blank lines, spaces
    around fields and one trailing comma."""

    bom: bool
    eol: str
    final_eol: bool
    blank: str
    blanks_before: list[int]
    pads: list[str]
    trailing_commas: list[bool]
    blanks_after: int


def styles(rows: int) -> st.SearchStrategy[Style]:
    def per_row(strategy: st.SearchStrategy[T]) -> st.SearchStrategy[list[T]]:
        return st.lists(strategy, min_size=rows, max_size=rows)

    return st.builds(Style, bom=st.booleans(), eol=st.sampled_from(["\n", "\r\n"]),
                     final_eol=st.booleans(), blank=st.sampled_from(["", " ", "\t"]),
                     blanks_before=per_row(st.integers(0, 2)),
                     pads=per_row(st.sampled_from(["", " ", "  "])),
                     trailing_commas=per_row(st.booleans()), blanks_after=st.integers(0, 2))


def render(fields: list[list[str]], style: Style) -> tuple[bytes, list[int]]:
    """The file's bytes and the 1-based line number of each row."""
    lines: list[str] = []
    numbers = []
    for row, blanks, pad, comma in zip(fields, style.blanks_before, style.pads,
                                       style.trailing_commas, strict=True):
        lines += [style.blank] * blanks
        lines.append(",".join(f"{pad}{field}{pad}" for field in row) + ("," if comma else ""))
        numbers.append(len(lines))
    lines += [style.blank] * style.blanks_after
    text = style.eol.join(lines) + (style.eol if style.final_eol else "")
    return ((BOM if style.bom else "") + text).encode(), numbers


@settings(FUZZ, max_examples=EXAMPLES["valid_tables"])
@given(data=st.data())
def _valid_tables(data: st.DataObject) -> None:
    """Every tolerated spelling of a valid table reads back as exactly the generated values."""
    CASES["valid_tables"] += 1
    table = data.draw(tables(), label="table")
    content, _ = render(table.fields, data.draw(styles(len(table.fields)), label="style"))
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, f"{table.kind}.txt", content)
        outcome = table.read(path)
    assert not isinstance(outcome, MotFormatError), str(outcome)
    _assert_table(outcome, table.kind, table.values)


# --------------------------------------------------------------------------- corrupted tables


@dataclass(frozen=True)
class Corrupted:
    """Rows after one corruption and what the reader must do with them; a rejection names
    bad_row's line (no line at all when bad_row is None)."""

    fields: list[list[str]]
    verdict: Verdict
    bad_row: int | None = None


NOT_NUMBERS = ["abc", "1.2.3", "--1", "0x10", "1e", ".", "e5", "1 2", "#", "\uff11x"]
NON_FINITE = ["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e400"]


def _with_field(fields: list[list[str]], row: int, column: int, value: str) -> list[list[str]]:
    copy = [list(r) for r in fields]
    copy[row][column] = value
    return copy


def _column_count(table: Table, fields: list[list[str]], row: int) -> Corrupted:
    """Row `row` has another column count. The first row fixes the width, so a first row of
    another allowed width makes the second row the odd one (or, alone, a valid file)."""
    if row > 0 or len(fields[0]) not in WIDTHS[table.kind]:
        return Corrupted(fields, "reject", row)
    return Corrupted(fields, "reject", 1) if len(fields) > 1 else Corrupted(fields, "either")


def _forbidden_values(table: Table) -> list[tuple[int, str]]:
    """(column, value) pairs the reader must reject, whatever the rest of the row holds."""
    bad = [(0, "0"), (0, "-3"), (0, "1.5"), (4, "0"), (4, "-0.5"), (5, "-0"), (5, "-7")]
    if table.seq_length is not None:
        bad.append((0, str(table.seq_length + 1)))
    if table.image_size is not None:  # boxes are at most 500 wide and high
        width, height = table.image_size
        bad += [(2, f"{width}.5"), (3, str(height + 1)), (2, "-1000"), (3, "-600")]
    if table.kind == "gt":
        bad += [(1, "0"), (1, "2.5")]
        if len(table.fields[0]) == 9:
            bad += [(6, "2"), (6, "0.5"), (7, "0"), (7, "1.5"), (8, "-0.01"), (8, "1.5")]
    elif table.kind == "results":
        bad += [(1, "-1"), (1, "0.5")]
    return bad


def text_in_field(data: st.DataObject, table: Table, row: int) -> Corrupted:
    column = data.draw(st.integers(0, len(table.fields[row]) - 1), label="column")
    word = data.draw(st.sampled_from(NOT_NUMBERS), label="word")
    return Corrupted(_with_field(table.fields, row, column, word), "reject", row)


def non_finite(data: st.DataObject, table: Table, row: int) -> Corrupted:
    column = data.draw(st.integers(0, len(table.fields[row]) - 1), label="column")
    value = data.draw(st.sampled_from(NON_FINITE), label="value")
    return Corrupted(_with_field(table.fields, row, column, value), "reject", row)


def forbidden_value(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """Frame 0 or past seqLength, w or h <= 0, a bad id, class, flag or visibility, or a box
    entirely outside the image."""
    column, value = data.draw(st.sampled_from(_forbidden_values(table)), label="value")
    return Corrupted(_with_field(table.fields, row, column, value), "reject", row)


def extra_column(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """A field more: '' only inside the line, since a final '' is the tolerated comma."""
    fields = [list(r) for r in table.fields]
    at = data.draw(st.integers(0, len(fields[row])), label="at")
    values = ["-1", "0", ""] if at < len(fields[row]) else ["-1", "0"]
    fields[row].insert(at, data.draw(st.sampled_from(values), label="value"))
    return _column_count(table, fields, row)


def missing_column(data: st.DataObject, table: Table, row: int) -> Corrupted:
    fields = [list(r) for r in table.fields]
    del fields[row][data.draw(st.integers(0, len(fields[row]) - 1), label="column")]
    return _column_count(table, fields, row)


def truncated(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """The line cut short: it may still be valid (3.25 -> 3.2), so any correct outcome."""
    line = ",".join(table.fields[row])
    cut = data.draw(st.integers(1, len(line) - 1), label="cut")
    fields = [list(r) for r in table.fields]
    fields[row] = line[:cut].split(",")
    return Corrupted(fields, "either")


def duplicated_row(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """The row again somewhere: gt and results reject the second (frame, id); det keeps it."""
    at = data.draw(st.integers(0, len(table.fields)), label="at")
    fields = table.fields[:at] + [list(table.fields[row])] + table.fields[at:]
    if table.kind == "det":
        return Corrupted(fields, "accept")
    return Corrupted(fields, "reject", max(at, row if row < at else row + 1))


def shuffled(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """Rows in any order, frames unsorted: the readers keep the file's order."""
    order = data.draw(st.permutations(range(len(table.fields))), label="order")
    return Corrupted([table.fields[i] for i in order], "accept")


def emptied(data: st.DataObject, table: Table, row: int) -> Corrupted:
    """No data line: det and results are empty tables, gt an error without a line."""
    return Corrupted([], "reject" if table.kind == "gt" else "accept")


CORRUPTIONS: dict[str, Callable[[st.DataObject, Table, int], Corrupted]] = {
    f.__name__: f for f in (text_in_field, non_finite, forbidden_value, extra_column,
                            missing_column, truncated, duplicated_row, shuffled, emptied)}


@settings(FUZZ, max_examples=EXAMPLES["corrupted_tables"])
@given(data=st.data())
def _corrupted_tables(data: st.DataObject) -> None:
    """One corruption: rejected at the corrupted line where the format forbids it, else
    read as the documented rules read it."""
    CASES["corrupted_tables"] += 1
    table = data.draw(tables(), label="table")
    name = data.draw(st.sampled_from(list(CORRUPTIONS)), label="corruption")
    row = data.draw(st.integers(0, len(table.fields) - 1), label="row")
    corrupted = CORRUPTIONS[name](data, table, row)
    style = data.draw(styles(len(corrupted.fields)), label="style")
    content, lines = render(corrupted.fields, style)
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, f"{table.kind}.txt", content)
        outcome = table.read(path)
    if isinstance(outcome, MotFormatError):
        assert corrupted.verdict != "accept", f"{name} must parse, got: {outcome}"
        _assert_names_file(outcome, path, content)
        if corrupted.verdict == "reject":
            line = None if corrupted.bad_row is None else lines[corrupted.bad_row]
            assert outcome.line == line, f"{name} must name line {line}, got: {outcome}"
    else:
        assert corrupted.verdict != "reject", f"{name} must be rejected"
        _assert_reference(outcome, table.kind, content)


# --------------------------------------------------------------------------- arbitrary input


TOKENS = ["1", "-1", "0", "3", "0.5", "1e3", "32768", "2147483648", "nan", "inf", "1e999",
          "", " ", "abc", "1_0", "\u0661", "\uff11", "+1", ".5", "5.", "-0", "0x1", BOM,
          "\x00", "1\x00", "\xa0"]
EOLS = ["\n", "\r\n", "\r", "\x0b", "\x0c", "\x1c", "\x85", "\u2028"]
INI_LINES = ["[Sequence]", "[sequence]", "[DEFAULT]", "[Other]", "[", "[]", "[Sequence",
             "name=S", "imDir=img1", "frameRate=25", "frameRate=0", "seqLength=3",
             "seqLength=-1", "seqLength=1.5", "seqLength: 2", "imWidth=64", "imHeight=48",
             "imExt=.jpg", "imExt=", "key", "=1", ":", "  indented", "; c", "# c",
             "%(x)s=1", ""]


def _joined(lines: list[str], eol: str, bom: bool) -> bytes:
    return ((BOM if bom else "") + eol.join(lines)).encode("utf-8")


@st.composite
def _mutated_tables(draw: st.DrawFn) -> bytes:
    """A valid table with a few bytes replaced, inserted or deleted: input close enough to
    valid that some of it parses, so the values get checked too."""
    table = draw(tables())
    content = bytearray(render(table.fields, draw(styles(len(table.fields))))[0])
    for _ in range(draw(st.integers(1, 3))):
        at = draw(st.integers(0, len(content)))
        byte = draw(st.sampled_from(b"0123456789.,-e \r\n") | st.integers(0, 255))
        edit = draw(st.sampled_from(["replace", "insert", "delete"]))
        if edit == "insert" or at == len(content):
            content.insert(at, byte)
        elif edit == "replace":
            content[at] = byte
        else:
            del content[at]
    return bytes(content)


arbitrary_files = st.one_of(
    _mutated_tables(),
    st.binary(max_size=300),
    st.text(max_size=300).map(lambda text: text.encode("utf-8", "surrogatepass")),
    st.builds(_joined, st.lists(st.lists(st.sampled_from(TOKENS), max_size=11).map(",".join),
                                max_size=6), st.sampled_from(EOLS), st.booleans()),
    st.builds(_joined, st.lists(st.sampled_from(INI_LINES), max_size=12), st.sampled_from(EOLS),
              st.booleans()),
)


@settings(FUZZ, max_examples=EXAMPLES["arbitrary_files"])
@given(content=arbitrary_files, seq_length=st.none() | st.integers(1, 1000),
       image_size=st.none() | st.tuples(st.integers(1, 4000), st.integers(1, 4000)))
def _arbitrary_files(content: bytes, seq_length: int | None,
                     image_size: tuple[int, int] | None) -> None:
    """Whatever the bytes, each reader returns values the documented rules agree with, or a
    MotFormatError."""
    CASES["arbitrary_files"] += 1
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, "input.txt", content)
        for kind, reader in READERS.items():
            outcome = _outcome(reader, path, seq_length=seq_length, image_size=image_size)
            if isinstance(outcome, MotFormatError):
                _assert_names_file(outcome, path, content)
            else:
                _assert_reference(outcome, kind, content)
        info = _outcome(read_seqinfo, path)
    if isinstance(info, MotFormatError):
        _assert_names_file(info, path, content)
    else:
        _assert_plausible(info)


# --------------------------------------------------------------------------- seqinfo.ini


@dataclass(frozen=True)
class Entry:
    """One line of the [Sequence] section; key is None for blank, comment and garbage lines."""

    key: str | None
    text: str


@dataclass(frozen=True)
class Ini:
    """A valid seqinfo.ini: its [Sequence] lines, their meaning, and the file around them
    (another section before or after it, BOM, line ends)."""

    entries: list[Entry]
    info: SeqInfo
    other: list[str]
    other_first: bool
    bom: bool
    eol: str
    final_eol: bool

    def index_of(self, key: str) -> int:
        return next(i for i, entry in enumerate(self.entries) if entry.key == key)


NAMES = st.text(string.ascii_letters + string.digits + "-_.", min_size=1, max_size=12)
FILLER = ["", "; a comment", "# a comment"]


@st.composite
def inis(draw: st.DrawFn) -> Ini:
    """Keys in any order, spaces around '=', comments, blank lines and an unknown key between."""
    rate = draw(st.integers(1, 240).map(float) | st.floats(1e-6, 1e3))
    sizes = {key: draw(st.integers(1, 100_000)) for key in ("seqLength", "imWidth", "imHeight")}
    name, im_dir = draw(NAMES), draw(NAMES)
    ext = draw(st.sampled_from([".jpg", "jpg", ".png", "png", ".JPG"]))
    spelled = {"name": name, "imDir": im_dir, "frameRate": draw(_spellings(rate)),
               **{key: draw(_spellings(float(size))) for key, size in sizes.items()},
               "imExt": ext}
    entries = []
    for key in draw(st.permutations(SEQINFO_KEYS)):
        entries += [Entry(None, text) for text in draw(st.lists(st.sampled_from(FILLER),
                                                                max_size=2))]
        around = draw(st.sampled_from(["", " "]))
        after = draw(st.sampled_from(["", " "]))
        entries.append(Entry(key, f"{key}{around}={around}{spelled[key]}{after}"))
    if draw(st.booleans()):
        entries.insert(draw(st.integers(0, len(entries))), Entry(None, "seqComment=by hand"))
    other = []  # another section, which may repeat keys: only [Sequence] counts
    if draw(st.booleans()):
        other = ["[Other]"] + [f"{key}={draw(st.sampled_from(['1', 'abc', '-5', '']))}"
                               for key in SEQINFO_KEYS if draw(st.booleans())]
    info = SeqInfo(name, im_dir, rate, sizes["seqLength"], sizes["imWidth"],
                   sizes["imHeight"], ext if ext.startswith(".") else "." + ext)
    return Ini(entries, info, other, draw(st.booleans()), draw(st.booleans()),
               draw(st.sampled_from(["\n", "\r\n"])), draw(st.booleans()))


def render_ini(ini: Ini, entries: list[Entry], header: str | None) -> tuple[bytes, list[int]]:
    """The file's bytes and the 1-based line number of each entry."""
    lines = list(ini.other) if ini.other_first else []
    if header is not None:
        lines.append(header)
    numbers = []
    for entry in entries:
        lines.append(entry.text)
        numbers.append(len(lines))
    if not ini.other_first:
        lines += ini.other
    text = ini.eol.join(lines) + (ini.eol if ini.final_eol else "")
    return ((BOM if ini.bom else "") + text).encode(), numbers


@dataclass(frozen=True)
class IniCase:
    """[Sequence] lines after one corruption and what read_seqinfo must do with them: a
    rejection contains message and, when line_known, names bad_entry's line (None: no line);
    a success equals expected when given."""

    entries: list[Entry]
    verdict: Verdict
    header: str | None = "[Sequence]"
    bad_entry: int | None = None
    line_known: bool = True
    message: str = ""
    expected: SeqInfo | None = None


BAD_SIZES = ["three", "1.5", "0", "-5", "-0", "nan", "inf", "1e999", "0x10", "2 3"]
BAD_RATES = ["0", "-25", "-0", "abc", "nan", "inf", "1e999"]


def _with_entry(ini: Ini, key: str, text: str) -> list[Entry]:
    return [Entry(key, text) if entry.key == key else entry for entry in ini.entries]


def intact(data: st.DataObject, ini: Ini) -> IniCase:
    return IniCase(ini.entries, "accept", expected=ini.info)


def dropped_key(data: st.DataObject, ini: Ini) -> IniCase:
    key = data.draw(st.sampled_from(SEQINFO_KEYS), label="key")
    return IniCase([e for e in ini.entries if e.key != key], "reject",
                   message=f"missing key '{key}'")


def emptied_value(data: st.DataObject, ini: Ini) -> IniCase:
    key = data.draw(st.sampled_from(SEQINFO_KEYS), label="key")
    return IniCase(_with_entry(ini, key, f"{key}="), "reject",
                   message=f"missing key '{key}'")


def bad_number(data: st.DataObject, ini: Ini) -> IniCase:
    """A length or size that is no positive integer, or a rate that is no positive number."""
    key = data.draw(st.sampled_from(list(SEQINFO_FIELDS)), label="key")
    value = data.draw(st.sampled_from(BAD_RATES if key == "frameRate" else BAD_SIZES),
                      label="value")
    return IniCase(_with_entry(ini, key, f"{key}={value}"), "reject",
                   bad_entry=ini.index_of(key), message=f"{key}={value!r} is not")


def duplicated_key(data: st.DataObject, ini: Ini) -> IniCase:
    """configparser refuses a key twice in a section, at the later of the two lines."""
    key = data.draw(st.sampled_from(SEQINFO_KEYS), label="key")
    at = data.draw(st.integers(0, len(ini.entries)), label="at")
    first = ini.index_of(key)
    entries = ini.entries[:at] + [Entry(key, f"{key}=1")] + ini.entries[at:]
    return IniCase(entries, "reject", bad_entry=max(at, first if first < at else first + 1),
                   message="DuplicateOptionError")


def no_header(data: st.DataObject, ini: Ini) -> IniCase:
    """Keys before any section, or (after [Other]) in the wrong section: either way an error."""
    return IniCase(ini.entries, "reject", header=None, line_known=False)


def renamed_header(data: st.DataObject, ini: Ini) -> IniCase:
    header = data.draw(st.sampled_from(["[sequence]", "[Seq]", "[ Sequence ]", "[Sequence 1]"]),
                       label="header")
    return IniCase(ini.entries, "reject", header=header,
                   message="no [Sequence] section")


def garbage_line(data: st.DataObject, ini: Ini) -> IniCase:
    """A line that is no key, section or comment; configparser names it, or no line."""
    at = data.draw(st.integers(0, len(ini.entries)), label="at")
    text = data.draw(st.sampled_from(["garbage", "[unclosed", "}{", "name", "\x00"]),
                     label="text")
    return IniCase(ini.entries[:at] + [Entry(None, text)] + ini.entries[at:], "reject",
                   line_known=False, message="not a valid ini file")


def truncated_ini(data: st.DataObject, ini: Ini) -> IniCase:
    """The file cut short inside some line: any correct outcome."""
    keep = data.draw(st.integers(0, len(ini.entries) - 1), label="keep")
    last = ini.entries[keep]
    cut = data.draw(st.integers(0, len(last.text)), label="cut")
    return IniCase(ini.entries[:keep] + [Entry(last.key, last.text[:cut])], "either")


INI_CORRUPTIONS: dict[str, Callable[[st.DataObject, Ini], IniCase]] = {
    f.__name__: f for f in (intact, dropped_key, emptied_value, bad_number, duplicated_key,
                            no_header, renamed_header, garbage_line, truncated_ini)}


@settings(FUZZ, max_examples=EXAMPLES["seqinfo_files"])
@given(data=st.data())
def _seqinfo_files(name: str, data: st.DataObject) -> None:
    """One corruption per run, a parameter rather than a draw, so that each gets its
    examples (drawn from the list, the rarer layouts some corruptions need went untried)."""
    CASES["seqinfo_files"] += 1
    ini = data.draw(inis(), label="seqinfo")
    case = INI_CORRUPTIONS[name](data, ini)
    content, lines = render_ini(ini, case.entries, case.header)
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, "seqinfo.ini", content)
        outcome = _outcome(read_seqinfo, path)
    if isinstance(outcome, MotFormatError):
        assert case.verdict != "accept", f"{name} must parse, got: {outcome}"
        _assert_names_file(outcome, path, content)
        assert case.message in str(outcome)
        if case.verdict == "reject" and case.line_known:
            line = None if case.bad_entry is None else lines[case.bad_entry]
            assert outcome.line == line, f"{name} must name line {line}, got: {outcome}"
    else:
        assert case.verdict != "reject", f"{name} must be rejected"
        if case.expected is not None:
            assert outcome == case.expected
        _assert_plausible(outcome)


# --------------------------------------------------------------------------- whole numbers


#: One valid line per file kind, and the integer columns a whole number is written into.
LINES: dict[Kind, list[str]] = {
    "gt": ["1", "1", "10", "20", "30", "40", "1", "1", "0.5"],
    "det": ["1", "-1", "10", "20", "30", "40", "0.9"],
    "results": ["1", "1", "10", "20", "30", "40", "0.9", "-1", "-1", "-1"]}
INTEGER_FIELDS: dict[str, tuple[Kind, int]] = {
    "gt-frame": ("gt", 0), "gt-id": ("gt", 1), "gt-class": ("gt", 7), "det-frame": ("det", 0),
    "results-frame": ("results", 0), "results-id": ("results", 1)}
SEQINFO_LINES = ["[Sequence]", "name=S", "imDir=img1", "frameRate=25", "seqLength=3",
                 "imWidth=64", "imHeight=48", "imExt=.jpg"]


@settings(FUZZ, max_examples=EXAMPLES["whole_numbers"])
@given(value=st.integers(0, 2**70))
def _whole_numbers(kind: Kind, column: int, value: int) -> None:
    """A whole number of any size, written in full, is read as itself or rejected: never
    wrapped into a narrower integer (no seqLength is given, so frames are unbounded)."""
    CASES["whole_numbers"] += 1
    fields = [str(value) if i == column else field for i, field in enumerate(LINES[kind])]
    content = ",".join(fields).encode()
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, f"{kind}.txt", content)
        outcome = _outcome(READERS[kind], path)
    if isinstance(outcome, MotFormatError):
        _assert_names_file(outcome, path, content)
    else:
        _assert_reference(outcome, kind, content)


@settings(FUZZ, max_examples=EXAMPLES["seqinfo_whole_numbers"])
@given(value=st.integers(1, 2**80))
def _seqinfo_whole_numbers(key: str, value: int) -> None:
    """seqLength, imWidth and imHeight are read as the integer written, or rejected."""
    CASES["seqinfo_whole_numbers"] += 1
    content = "\n".join(f"{key}={value}" if line.startswith(f"{key}=") else line
                        for line in SEQINFO_LINES).encode()
    with tempfile.TemporaryDirectory() as folder:
        path = _write(folder, "seqinfo.ini", content)
        outcome = _outcome(read_seqinfo, path)
    if isinstance(outcome, MotFormatError):
        _assert_names_file(outcome, path, content)
    else:
        assert getattr(outcome, SEQINFO_FIELDS[key]) == value


# --------------------------------------------------------------------------- the tests


def _run(prop: Callable[[], None], name: str, request: pytest.FixtureRequest,
         capsys: pytest.CaptureFixture[str]) -> None:
    """Run one property, show how many cases it tried (on the terminal, and as the
    hypothesis_cases property of --junitxml), and fail if it tried too few."""
    before = CASES[name]
    prop()
    tried = CASES[name] - before
    request.node.user_properties.append(("hypothesis_cases", tried))
    with capsys.disabled():
        print(f"\n{request.node.name}: {tried} cases", end=" ")
    assert tried >= EXAMPLES[name]


def test_valid_tables_parse_to_the_generated_values(request, capsys):
    _run(_valid_tables, "valid_tables", request, capsys)


def test_corrupted_tables_are_read_right_or_rejected_at_their_line(request, capsys):
    _run(_corrupted_tables, "corrupted_tables", request, capsys)


def test_arbitrary_bytes_raise_nothing_but_mot_format_errors(request, capsys):
    _run(_arbitrary_files, "arbitrary_files", request, capsys)


@pytest.mark.parametrize("corruption", list(INI_CORRUPTIONS))
def test_seqinfo_is_read_right_or_rejected(corruption, request, capsys):
    _run(lambda: _seqinfo_files(corruption), "seqinfo_files", request, capsys)


@pytest.mark.parametrize("kind, column", list(INTEGER_FIELDS.values()), ids=list(INTEGER_FIELDS))
def test_integer_columns_hold_any_whole_number(kind, column, request, capsys):
    _run(lambda: _whole_numbers(kind, column), "whole_numbers", request, capsys)


@pytest.mark.parametrize("key", ["seqLength", "imWidth", "imHeight"])
def test_seqinfo_sizes_hold_any_whole_number(key, request, capsys):
    _run(lambda: _seqinfo_whole_numbers(key), "seqinfo_whole_numbers", request, capsys)
