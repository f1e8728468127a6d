"""How every `bin/` script reports bad input: one line, exit status 2, no traceback.

    from jaxdepth import cli
    ...
    if __name__ == "__main__":
        cli.run(main)

`cli.run(main)` replaces `absl.app.run(main)`. A bad flag (unknown, malformed, required and
missing) and any user-facing error raised by `main` -- `ConfigError` (names the flag),
`DataError` (names the file and line), `OSError` (a missing, unreadable or read-only path),
`pickle.UnpicklingError`, a diverged run, `app.UsageError` -- print
`<script>: <message>` on one line of stderr and exit with status 2. `--verbose` shows the
traceback instead (for bug reports). Anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import os
import pickle
import sys
from typing import Callable, Sequence, Tuple, Type

from absl import app, flags

from jaxdepth.config import ConfigError, require_writable
from jaxdepth.config.flags import define_flags, grouped_help_parser
from jaxdepth.config.tools import ReportingFlags
from jaxdepth.data.errors import DataError
from jaxdepth.data.io import atomic_open

EXIT_BAD_INPUT = 2

define_flags(ReportingFlags)


def user_errors(extra: Sequence[Type[BaseException]] = ()) -> Tuple[Type[BaseException], ...]:
    """The exception classes that mean bad input rather than a bug in jaxdepth."""
    out = [ConfigError, DataError, OSError, pickle.UnpicklingError, app.UsageError]
    loop = sys.modules.get("jaxdepth.training.loop")   # imported only by scripts that train
    if loop is not None and hasattr(loop, "TrainingDiverged"):
        out.append(loop.TrainingDiverged)
    return tuple(out) + tuple(extra)


def one_line(err: BaseException) -> str:
    """The message of an error as one line (OSError: '<path>: <reason>')."""
    if isinstance(err, OSError) and err.strerror and err.filename is not None:
        text = f"{err.filename}: {err.strerror}"
        if err.filename2 is not None:
            text += f" (-> {err.filename2})"
    else:
        text = str(err) or type(err).__name__
    return " ".join(text.split())


def script_name() -> str:
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "jaxdepth"


def fail(message: str) -> None:
    """Prints `<script>: message` on stderr and exits with status 2."""
    sys.stderr.write(f"{script_name()}: {' '.join(str(message).split())}\n")
    sys.stderr.flush()
    sys.exit(EXIT_BAD_INPUT)


def _verbose() -> bool:
    try:
        return bool(flags.FLAGS["verbose"].value)
    except (KeyError, flags.UnparsedFlagAccessError):
        return "--verbose" in sys.argv


def _parse_flags(argv):
    """absl's flag parsing, with a bad flag reported like any other bad input."""
    try:
        return flags.FLAGS(argv)
    except flags.Error as err:
        fail(f"{err} (--helpfull lists the flags)")


def run(main: Callable, extra_errors: Sequence[Type[BaseException]] = (),
        flags_parser: Callable = None) -> None:
    """`absl.app.run(main)` with jaxdepth's error reporting (module docstring).

    extra_errors: further exception classes this script reports as bad input (for example
    ValueError where the library it calls raises it for bad arguments).
    flags_parser: replaces the flag parsing (absl's `flags_parser`); by default
    `jaxdepth.config.flags.grouped_help_parser` over the script's docstring: `--help` lists
    the script's own flags with their help and exits 0, `--helpfull` adds absl's.
    """
    def wrapped(argv):
        try:
            return main(argv)
        except user_errors(extra_errors) as err:
            if _verbose():
                raise
            fail(one_line(err))

    if flags_parser is None:   # every script: --help lists its own flags, grouped
        flags_parser = grouped_help_parser(getattr(sys.modules["__main__"], "__doc__", "") or "",
                                           parse=_parse_flags)
    app.run(wrapped, flags_parser=flags_parser)


# ----------------------------------------------------------------------------- outputs

def check_writable(path: str, flag: str, is_dir: bool = False) -> None:
    """Fails early, naming --flag, when `path` (a file, or with is_dir a folder) could not be
    written: checked before the long work, so none of it is lost to a read-only folder."""
    require_writable(flag, path, is_dir)


def write_text_atomic(path: str, text: str) -> None:
    """Writes `path` through a temporary file in the same folder and a rename, so a reader
    (or a crash) never sees a half-written file."""
    with atomic_open(path) as fh:
        fh.write(text)
