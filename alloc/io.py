"""Output files: the path check every command runs before any work, the one atomic writer,
and strict JSON.

Every writer of the toolkit goes through here, so that one rule holds for all of them:

- a path is checked before any run (:func:`check_output_path`): only a new path or an
  existing regular file may be written; a directory, a device, a FIFO or a symbolic link is
  bad input (replacing a link would replace the link, not its target; replacing a device
  would put a regular file in its place);
- a file is written to a temporary file in the same directory and moved over the target
  with :func:`os.replace` only once complete (:func:`atomic_writer`), so an interrupt, a
  signal or a full disk leaves either the complete new file or the old one, never a
  truncated one;
- ``-`` means standard output where a command accepts it.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import sys
import tempfile
import tomllib
from collections.abc import Iterator
from enum import Enum
from typing import IO, Any

import numpy as np

from .errors import ConfigError, OutputError

__all__ = ["check_output_path", "check_output_paths", "atomic_writer", "write_text",
           "json_safe", "STDOUT", "read_input", "parse_toml", "MAX_INPUT_BYTES"]

STDOUT = "-"
#: bytes: the largest scenario file or sweep spec read (inputs are small TOML texts; a
#: device or a runaway file is refused instead of read into memory)
MAX_INPUT_BYTES = 2**20


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_output_path(path: str | os.PathLike, allow_stdout: bool = False) -> None:
    """Raise :class:`ConfigError` when ``path`` cannot be written, before any run.

    Accepted: a new path in an existing, writable directory, or an existing regular file
    (not a symbolic link) that may be written; ``-`` (standard output) when
    ``allow_stdout``.  The directory is probed by creating (and removing) a temporary file
    in it, which is what the atomic writer will do.
    """
    path = os.fspath(path)
    if path == STDOUT and allow_stdout:
        if sys.stdout is None:  # started with ``>&-``
            raise ConfigError("cannot write -: standard output is closed; give a file name")
        return
    if not path:
        raise ConfigError("cannot write '': give a file name")
    name = os.path.basename(path)
    if os.path.lexists(path):
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode):
            raise ConfigError(f"cannot write {path}: it is a symbolic link; give the path of "
                              f"its target ({os.path.realpath(path)}) or a new file name")
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"cannot write {path}: it is a directory; give a file name")
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"cannot write {path}: it is {_kind(st.st_mode)}, not a regular "
                              "file; give a regular file or a new path")
        if not os.access(path, os.W_OK):
            raise ConfigError(f"cannot write {path}: permission denied")
    elif not name or name in (".", ".."):
        raise ConfigError(f"cannot write {path}: give a file name")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise ConfigError(f"cannot write {path}: directory {d} does not exist")
    try:
        name_max = os.pathconf(d, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(os.fsencode(name)) + 16 > name_max:  # room for the temporary file's affixes
        raise ConfigError(f"cannot write {path[:80]}...: the file name is too long "
                          f"({len(os.fsencode(name))} bytes; at most {name_max - 16})")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{name}.", suffix=".part", dir=d)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror or exc} (in {d})") from None
    os.close(fd)
    os.unlink(probe)


def read_input(path: str | os.PathLike, what: str, limit: int | None = MAX_INPUT_BYTES
               ) -> bytes:
    """The bytes of an input file, which must be a regular file of at most ``limit`` bytes.

    Inputs are checked as outputs are: a directory, a FIFO (whose read would block until a
    writer comes), a device (``/dev/zero`` never ends) or a socket is bad input, refused
    before it is opened for reading; ``what`` names the input in the one-line error.
    """
    path = os.fspath(path)
    shown = path if len(path) <= 200 else path[:200] + "..."
    try:
        st = os.stat(path)  # a symbolic link to a regular file is read through
    except FileNotFoundError:
        raise ConfigError(f"cannot read {what} {shown}: no such file") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read {what} {shown}: "
                          f"{getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"cannot read {what} {shown}: it is {_kind(st.st_mode)}, not a "
                          "regular file; give a regular file")
    cap = math.inf if limit is None else limit

    def too_big(size: str) -> ConfigError:
        return ConfigError(f"cannot read {what} {shown}: {size} bytes, more than the "
                           f"{limit} accepted ({limit / 2**20:g} MiB)")

    if st.st_size > cap:
        raise too_big(str(st.st_size))
    try:
        # O_NONBLOCK: should the path have become a FIFO since the stat, open does not wait
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {shown}: {exc.strerror or exc}") from None
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ConfigError(f"cannot read {what} {shown}: not a regular file")
        data = fh.read() if limit is None else fh.read(limit + 1)
    if len(data) > cap:
        raise too_big(f"over {limit}")
    return data


def parse_toml(raw: bytes, what: str) -> dict[str, Any]:
    """TOML from the bytes of an input (``what`` names it): UTF-8 and valid TOML, or one
    line saying where it is not; a value nested so deeply that the parser would recurse
    past Python's limit is refused too."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                          f"{exc.start}); TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} is not valid TOML: "
                          + str(exc).replace("\n", " ")) from None
    except RecursionError:
        raise ConfigError(f"{what} is nested too deeply (arrays or tables inside each other "
                          "hundreds of levels down); no scenario or spec needs more than a "
                          "few levels") from None


def check_output_paths(paths: dict[str, str | os.PathLike | None],
                       allow_stdout: bool = False) -> None:
    """Check several outputs of one command (option name -> path); no two may be the same
    file, and at most one may be standard output."""
    seen: dict[str, str] = {}
    for opt, path in paths.items():
        if not path:
            continue
        check_output_path(path, allow_stdout=allow_stdout)
        key = STDOUT if os.fspath(path) == STDOUT else os.path.realpath(path)
        if key in seen:
            what = "standard output" if key == STDOUT else f"the same file {path}"
            raise ConfigError(f"{seen[key]} and {opt} both name {what}; give two different "
                              "files")
        seen[key] = opt


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike, mode: str = "w", **open_kw) -> Iterator[IO]:
    """Open ``path`` for writing through a temporary file in its directory.

    On success the temporary file is moved over ``path`` (:func:`os.replace`); on any
    exception, KeyboardInterrupt included, it is removed and ``path`` is left as it was.
    ``-`` writes to standard output (not atomic: a pipe has no old content to keep).

    Raises
    ------
    ConfigError
        When ``path`` is not a regular file or a new path (checked again here: the target
        may have changed since :func:`check_output_path`).
    OutputError
        When writing fails (e.g. the disk is full); the message names the file.
    """
    path = os.fspath(path)
    if path == STDOUT:
        stream = sys.stdout.buffer if "b" in mode else sys.stdout
        yield stream
        stream.flush()
        return
    check_output_path(path)
    d = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part",
                                   dir=d)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        try:
            with os.fdopen(fd, mode, **open_kw) as fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            if os.path.lexists(path):
                st = os.lstat(path)
                if not stat.S_ISREG(st.st_mode):
                    raise ConfigError(f"cannot write {path}: it is {_kind(st.st_mode)} now")
                os.chmod(tmp, stat.S_IMODE(st.st_mode))
            else:
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private
            os.replace(tmp, path)
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (or to standard output for ``-``)."""
    with atomic_writer(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def json_safe(x: Any) -> Any:
    """Plain JSON types throughout, for every JSON writer of the toolkit.

    Infinite values become the strings ``"inf"``/``"-inf"`` (a limit that is not set) and NaN
    becomes ``None``: JSON has neither.  Enums (statuses) become their lowercase names.
    The numeric arrays of results never reach here with non-finite values (runs keep only
    finite rows), so ``None`` and ``"inf"`` appear only where a value is absent or unset.
    """
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return [json_safe(v) for v in x.tolist()]
    if isinstance(x, Enum):
        return x.name.lower()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x
