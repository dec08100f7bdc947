"""MOTChallenge sequences: frame ranges and halves, sequence folders, their discovery, and
the DPM/FRCNN/SDP copies of one sequence."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Sequence as SequenceType
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from msdoas.errors import MotFormatError
from msdoas.mot.formats import SeqInfo, read_det, read_gt, read_seqinfo

DETECTORS = ("DPM", "FRCNN", "SDP")
_DETECTOR_SUFFIX = re.compile(r"^(?P<base>.+)-(?P<detector>DPM|FRCNN|SDP)$")


#: frames first..last of a sequence, both included (frame numbers as in its files)
FrameRange = tuple[int, int]


def cut_frames(table: pd.DataFrame, frames: FrameRange | None) -> pd.DataFrame:
    """The rows of a gt, det or results table in ``frames`` (all of them for None), with
    their frame numbers kept (TrackEval scores the frames a table has)."""
    if frames is None:
        return table
    frame = table["frame"].to_numpy()
    return table[(frame >= frames[0]) & (frame <= frames[1])].reset_index(drop=True)


def halves(seq_length: int) -> tuple[FrameRange, FrameRange]:
    """The "MOT17 val-half" split of ByteTrack's ``convert_mot17_to_coco.py`` (which
    OC-SORT and BoT-SORT report on too): frames 1..L//2+1 to learn from, L//2+2..L to track
    and score."""
    if seq_length < 4:
        raise ValueError(f"a sequence of {seq_length} frames has no halves to split")
    middle = seq_length // 2 + 1
    return (1, middle), (middle + 1, seq_length)


def parse_frame_range(text: str) -> FrameRange | None:
    """``FIRST:LAST`` (as the rules pass a range), or ``all``."""
    if text == "all":
        return None
    first, sep, last = text.partition(":")
    if not sep or not first.isdigit() or not last.isdigit() or int(first) > int(last) \
            or int(first) < 1:
        raise ValueError(f"a frame range is FIRST:LAST with 1 <= FIRST <= LAST, or all; "
                         f"not {text!r}")
    return int(first), int(last)


def format_frame_range(frames: FrameRange | None) -> str:
    return "all" if frames is None else f"{frames[0]}:{frames[1]}"


@dataclass(frozen=True)
class Sequence:
    """One sequence folder: ``seqinfo.ini``, ``img1/``, ``gt/gt.txt`` and ``det/det.txt``."""

    path: Path
    split: str
    name: str
    base: str
    detector: str | None
    info: SeqInfo

    @property
    def gt_path(self) -> Path:
        return self.path / "gt" / "gt.txt"

    @property
    def det_path(self) -> Path:
        return self.path / "det" / "det.txt"

    @property
    def image_dir(self) -> Path:
        return self.path / self.info.im_dir

    @property
    def has_gt(self) -> bool:
        return self.gt_path.is_file()

    def image_path(self, frame: int) -> Path:
        return self.image_dir / f"{frame:06d}{self.info.im_ext}"

    def read_gt(self) -> pd.DataFrame:
        return read_gt(self.gt_path, self.info.seq_length,
                       (self.info.im_width, self.info.im_height))

    def read_det(self) -> pd.DataFrame:
        return read_det(self.det_path, self.info.seq_length,
                        (self.info.im_width, self.info.im_height))

    def check_images(self) -> None:
        """Raise naming the first missing frame image, so no stage silently skips frames."""
        if not self.image_dir.is_dir():
            raise MotFormatError(self.image_dir, None, "image folder is missing",
                                 f"put the {self.info.seq_length} frames there as 000001"
                                 f"{self.info.im_ext} ...")
        present = {p.name for p in self.image_dir.iterdir()}
        missing = [f for f in range(1, self.info.seq_length + 1)
                   if f"{f:06d}{self.info.im_ext}" not in present]
        if missing:
            raise MotFormatError(self.image_path(missing[0]), None,
                                 f"frame image missing ({len(missing)} of "
                                 f"{self.info.seq_length} frames missing)",
                                 "restore the images, or lower seqLength in seqinfo.ini")


def split_detector(name: str) -> tuple[str, str | None]:
    """``MOT17-02-FRCNN`` -> (``MOT17-02``, ``FRCNN``); ``TUD-Campus`` -> (``TUD-Campus``, None)."""
    match = _DETECTOR_SUFFIX.match(name)
    if match:
        return match["base"], match["detector"]
    return name, None


def load_sequence(path: str | Path, split: str = "") -> Sequence:
    path = Path(path)
    info = read_seqinfo(path / "seqinfo.ini")
    base, detector = split_detector(path.name)
    return Sequence(path=path, split=split, name=path.name, base=base, detector=detector,
                    info=info)


def discover_sequences(root: str | Path, splits: SequenceType[str] = ("train", "test")
                       ) -> list[Sequence]:
    """Sequences under a MOTChallenge root (``<root>/<split>/<seq>/seqinfo.ini``).

    A root without split folders (sequences directly inside) is read as split ``""``.
    """
    root = Path(root)
    if not root.is_dir():
        raise MotFormatError(root, None, "dataset root is not a folder",
                             "set dataset.root in config.yaml to a MOTChallenge folder "
                             "(with train/ and test/), or to null for the synthetic default")
    found: list[Sequence] = []
    split_dirs = [(s, root / s) for s in splits if (root / s).is_dir()]
    if not split_dirs:
        split_dirs = [("", root)]
    for split, folder in split_dirs:
        for child in sorted(folder.iterdir()):
            if child.is_dir() and (child / "seqinfo.ini").is_file():
                found.append(load_sequence(child, split))
    if not found:
        raise MotFormatError(root, None, "no sequence folders (with seqinfo.ini) found",
                             f"lay sequences out as {root}/train/<SEQ>/seqinfo.ini")
    return found


_DETECTOR_PREFERENCE = {"FRCNN": 0, "SDP": 1, "DPM": 2, None: 3}


def preferred_detector(detectors: Iterable[str | None]) -> str | None:
    """The copy whose folder is read for images and gt when copies are interchangeable."""
    return min(detectors, key=lambda d: _DETECTOR_PREFERENCE.get(d, 4))


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def unique_sequences(sequences: Iterable[Sequence]) -> list[Sequence]:
    """One sequence per (split, base): the DPM/FRCNN/SDP copies share images and gt.

    Raises if copies of one sequence carry different gt files, since crops taken from one
    copy would then be wrong for the others.
    """
    groups: dict[tuple[str, str], list[Sequence]] = {}
    for seq in sequences:
        groups.setdefault((seq.split, seq.base), []).append(seq)
    chosen = []
    for (_, _), members in sorted(groups.items()):
        members.sort(key=lambda s: _DETECTOR_PREFERENCE.get(s.detector, 4))
        with_gt = [m for m in members if m.has_gt]
        if len(with_gt) > 1:
            reference = _file_digest(with_gt[0].gt_path)
            for other in with_gt[1:]:
                if _file_digest(other.gt_path) != reference:
                    raise MotFormatError(other.gt_path, None,
                                         f"gt differs from {with_gt[0].gt_path} although both "
                                         f"are copies of {other.base}",
                                         "give every detector copy of a sequence the same gt")
        chosen.append(members[0])
    return chosen
