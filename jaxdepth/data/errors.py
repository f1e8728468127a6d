"""Errors raised by the data layer: each names the file (and line) that is at fault."""
from __future__ import annotations

from typing import Optional


class DataError(ValueError):
    """Bad input data: a missing or unreadable file, a malformed line, a missing key.

    `path` and `line` (1-based) locate the problem; both appear in the message.
    """

    def __init__(self, message: str, path: Optional[str] = None, line: Optional[int] = None):
        self.path = None if path is None else str(path)
        self.line = line
        where = ""
        if self.path is not None:
            where = self.path if line is None else f"{self.path}:{line}"
            where += ": "
        super().__init__(where + message)
        self.reason = message


class SplitFileError(DataError):
    """A split file line does not have the form `<folder> <frame_index> [l|r]`."""


class CalibrationError(DataError):
    """A calibration / oxts / pose file is missing a key or has malformed values."""


class ImageError(DataError):
    """An image (or depth map) is missing, unreadable or truncated."""


class MissingFrameError(DataError):
    """A frame a sample needs (for example the target's -1 neighbour) is not on disk."""
