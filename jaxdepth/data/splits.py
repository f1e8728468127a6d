"""Monodepth2 split files: one sample per line, `<folder> <frame_index> <side>`.

Raw KITTI lines look like `2011_09_26/2011_09_26_drive_0002_sync 0000000069 l`; odometry lines
like `9 0 l` (the folder field is the sequence number). `l` is the left colour camera
(image_02 / image_2), `r` the right one (image_03 / image_3). Blank lines and lines starting
with `#` are ignored. Errors name the file and the 1-based line number.

The split files shipped with jaxdepth live in `splits/<name>/` at the repository root: all of
Monodepth2's (public repository nianticlabs/monodepth2, commit b676244), byte for byte. Training
splits are folders with train_files.txt / val_files.txt (`TRAIN_SPLITS`); evaluation splits are
named as Monodepth2's --eval_split names them (`SHIPPED_SPLITS`).
"""
from __future__ import annotations

import os
import pathlib
from typing import Iterable, List, NamedTuple, Optional, Tuple

import numpy as np

from jaxdepth.data.errors import SplitFileError

SIDES = ("l", "r")

# Training splits shipped in the repository: splits/<name>/{train,val}_files.txt (Monodepth2's
# --split choices; odom is KITTI odometry, for --dataset kitti_odom).
TRAIN_SPLITS = ("eigen_zhou", "eigen_full", "odom", "benchmark")

# Named test splits shipped in the repository (Monodepth2's files, verbatim). The keys include
# Monodepth2's --eval_split names: odom_9 / odom_10 are its names for the odometry sequences
# (odom_09 / odom_10 the same files); benchmark is the KITTI depth-prediction benchmark's test
# set (500 lines `image <index>`: images of the benchmark's test_depth_prediction_anonymous
# folder, whose ground truth is not public).
SHIPPED_SPLITS = {
    "eigen": "eigen/test_files.txt",
    "eigen_benchmark": "eigen_benchmark/test_files.txt",
    "benchmark": "benchmark/test_files.txt",
    "odom_09": "odom/test_files_09.txt",
    "odom_10": "odom/test_files_10.txt",
    "odom_9": "odom/test_files_09.txt",
}

# Monodepth2's --eval_eigen_to_benchmark map: for each eigen_benchmark test line, its index in
# the eigen test split (int64, no pickled objects).
EIGEN_TO_BENCHMARK_IDS = "benchmark/eigen_to_benchmark_ids.npy"
# The KITTI raw archives Monodepth2 trains and evaluates on (one URL per line).
KITTI_ARCHIVES = "kitti_archives_to_download.txt"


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


def shipped_train_split_file(name: str, which: str = "train",
                             root: Optional[os.PathLike] = None) -> pathlib.Path:
    """Path of splits/<name>/<which>_files.txt for a shipped training split (`TRAIN_SPLITS`)."""
    if name not in TRAIN_SPLITS:
        raise SplitFileError(f"unknown training split {name!r}; shipped: {list(TRAIN_SPLITS)}")
    path = pathlib.Path(root or splits_dir()) / name / f"{which}_files.txt"
    if not path.is_file():
        raise SplitFileError(f"split {name!r} has no {which}_files.txt", str(path))
    return path


def eigen_to_benchmark_ids(root: Optional[os.PathLike] = None):
    """(652,) int64: the eigen test-split index of each eigen_benchmark line (Monodepth2's
    splits/benchmark/eigen_to_benchmark_ids.npy, read without unpickling)."""
    path = pathlib.Path(root or splits_dir()) / EIGEN_TO_BENCHMARK_IDS
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SplitFileError(f"cannot read the eigen-to-benchmark map ({err})", str(path)) from None
