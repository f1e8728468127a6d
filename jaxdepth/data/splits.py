"""Monodepth2 split files: one sample per line, `<folder> <frame_index> <side>`.

Raw KITTI lines look like `2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`; odometry lines
like `9 0 l` (the folder field is the sequence number). `l` is the left colour camera
(image_02 / image_2), `r` the right one (image_03 / image_3). Blank lines and lines starting
with `#` are ignored. Errors name the file and the 1-based line number.

The split files shipped with jaxdepth live in `splits/<name>/` at the repository root.
"""
from __future__ import annotations

import os
import pathlib
from typing import Iterable, List, NamedTuple, Optional, Sequence, Tuple

from jaxdepth.data.errors import SplitFileError

SIDES = ("l", "r")

# Named test splits shipped in the repository (Monodepth2's files, verbatim).
SHIPPED_SPLITS = {
    "eigen": "eigen/test_files.txt",
    "eigen_benchmark": "eigen_benchmark/test_files.txt",
    "odom_09": "odom/test_files_09.txt",
    "odom_10": "odom/test_files_10.txt",
}


class SplitLine(NamedTuple):
    """One parsed split line. `line` is 1-based in `source` (a path or '<lines>')."""

    folder: str
    frame_index: int
    side: str
    line: int = 0
    source: str = "<lines>"

    def __str__(self):
        return f"{self.folder} {self.frame_index} {self.side}"


def parse_split_line(text: str, line: int = 0, source: str = "<lines>") -> SplitLine:
    """Parses one non-blank line; raises SplitFileError naming `source:line` and the text."""
    parts = text.split()
    if len(parts) not in (2, 3):
        raise SplitFileError(
            f"expected '<folder> <frame_index> <l|r>', got {len(parts)} field(s): {text!r}",
            source, line)
    folder, frame = parts[0], parts[1]
    side = parts[2] if len(parts) == 3 else "l"
    try:
        frame_index = int(frame)
    except ValueError:
        raise SplitFileError(f"frame index {frame!r} is not an integer: {text!r}",
                             source, line) from None
    if frame_index < 0:
        raise SplitFileError(f"negative frame index {frame_index}: {text!r}", source, line)
    if side not in SIDES:
        raise SplitFileError(f"side {side!r} is not one of {SIDES}: {text!r}", source, line)
    return SplitLine(folder, frame_index, side, line, source)


def parse_split_lines(lines: Iterable[str], source: str = "<lines>",
                      skip_bad: bool = False
                      ) -> Tuple[List[SplitLine], List[SplitFileError]]:
    """Parses split lines. Returns (samples, errors); errors is empty unless `skip_bad`.

    Without `skip_bad` the first malformed line raises SplitFileError.
    """
    out, errors = [], []
    for number, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        try:
            out.append(parse_split_line(text, number, source))
        except SplitFileError as err:
            if not skip_bad:
                raise
            errors.append(err)
    return out, errors


def read_split_file(path, skip_bad: bool = False
                    ) -> Tuple[List[SplitLine], List[SplitFileError]]:
    """Reads and parses a split file (see `parse_split_lines`)."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as err:
        raise SplitFileError(f"cannot read split file ({err.strerror})", path) from None
    except UnicodeDecodeError:
        raise SplitFileError("split file is not UTF-8 text", path) from None
    return parse_split_lines(lines, path, skip_bad)


def splits_dir() -> pathlib.Path:
    """The repository's `splits/` folder (next to the `jaxdepth` package)."""
    return pathlib.Path(__file__).resolve().parents[2] / "splits"


def shipped_split_file(name: str, root: Optional[os.PathLike] = None) -> pathlib.Path:
    """Path of a named split shipped with jaxdepth: 'eigen', 'eigen_benchmark', 'odom_09', ..."""
    if name not in SHIPPED_SPLITS:
        raise SplitFileError(f"unknown split {name!r}; shipped splits: "
                             f"{sorted(SHIPPED_SPLITS)} (or pass a split file)")
    path = pathlib.Path(root or splits_dir()) / SHIPPED_SPLITS[name]
    if not path.is_file():
        raise SplitFileError(f"split {name!r} is not installed", str(path))
    return path


def format_split_lines(samples: Sequence[SplitLine]) -> str:
    """Inverse of `parse_split_lines` (Monodepth2's format, one line per sample)."""
    return "".join(f"{s}\n" for s in samples)
