"""Who may write a sweep directory: one sweep process at a time, and only among its own files.

A sweep directory is owned through its lock file ``_lock`` (Parquet readers skip names that
start with ``_``, as they skip ``_sweep.json``).  The lock is an exclusive ``flock`` on that
file, taken without waiting, so two processes cannot both hold it (the kernel decides, not a
check-then-create that two processes could pass together).  The file records the owner's
pid, host and start time, so that a second sweep is refused with one line naming them.  The
kernel drops a ``flock`` when its process dies, however it dies (``kill -9`` included), so a
lock file whose lock can be taken is stale by construction: its previous owner is gone.  Such
a lock is taken over, and :meth:`SweepLock.acquire` says so (``stale``).

A directory that is not empty and holds a file that is not a sweep's (:data:`OWN_NAMES`,
``part-*.parquet`` and their temporary files) is someone else's: a sweep is refused there
before any run, so it never writes among the user's files (and a later ``read_table`` of the
directory never meets them).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import stat
import time
from pathlib import Path

from tiltalloc.alloc.errors import ConfigError

try:  # POSIX; without it (Windows) the lock file alone, created exclusively, is the lock
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

__all__ = ["LOCK_NAME", "OWN_NAMES", "SweepLock", "check_out_dir", "foreign_entries"]

#: the lock file's name (a leading ``_``: not data to a Parquet reader)
LOCK_NAME = "_lock"
#: the metadata files a sweep writes beside its parts
OWN_NAMES = frozenset({LOCK_NAME, "_spec.toml", "_sweep.json", "_versions.json"})
_OWN = re.compile(r"(part-\d+-\d+\.parquet|\.part-.*\.tmp|\.probe-[0-9a-f]+)\Z")


def foreign_entries(out: Path) -> list[str]:
    """Names in ``out`` that a sweep does not write (sorted)."""
    return sorted(n for n in os.listdir(out) if n not in OWN_NAMES and not _OWN.match(n))


def check_out_dir(out: str | os.PathLike) -> None:
    """Refuse an ``--out`` that is not a directory a sweep may own, before anything is written.

    Accepted: a new path (its parent is created as needed) or an existing directory (not a
    symbolic link) that is empty or holds only a sweep's own files.
    """
    text = os.fspath(out)
    if not text.strip():
        raise ConfigError("--out '': give the sweep's output directory (a new or a sweep's "
                          "directory)")
    if os.path.lexists(text):
        st = os.lstat(text)
        if stat.S_ISLNK(st.st_mode):
            raise ConfigError(f"--out {text} is a symbolic link; give the directory itself "
                              f"({os.path.realpath(text)}) or a new path")
        if not stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"--out {text} is a file, not a directory; give a new path or a "
                              "sweep's directory")
        try:
            foreign = foreign_entries(out)
        except OSError as exc:
            raise ConfigError(f"cannot read the sweep output --out {text}: "
                              f"{exc.strerror or type(exc).__name__}") from None
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise ConfigError(f"--out {text} is not a sweep's directory (it holds "
                              f"{foreign[0]!r}{more}); give a new or an empty directory")


class SweepLock:
    """The exclusive ownership of one sweep directory (see the module's text)."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_NAME
        self._fd: int | None = None
        #: the previous owner's record when a stale lock was taken over, else None
        self.stale: dict | None = None

    def _record(self) -> dict:
        return {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    @staticmethod
    def _read(fd: int) -> dict | None:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 4096)
        if not raw.strip():
            return None
        try:
            rec = json.loads(raw)
        except ValueError:
            return {"pid": "?", "host": "?", "started": "?"}
        return rec if isinstance(rec, dict) else {"pid": "?", "host": "?", "started": "?"}

    def _busy(self, rec: dict | None) -> ConfigError:
        who = ("another process" if rec is None else
               f"pid {rec.get('pid', '?')} on {rec.get('host', '?')} since "
               f"{rec.get('started', '?')}")
        return ConfigError(f"--out {self.path.parent} is being written by another sweep "
                           f"({who}); wait for it to end or give another --out")

    def acquire(self) -> SweepLock:
        """Take the lock, or raise :class:`ConfigError` naming its live owner."""
        while True:
            flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
            if fcntl is None:  # pragma: no cover
                flags |= os.O_EXCL
            try:
                fd = os.open(self.path, flags, 0o644)
            except FileExistsError:  # pragma: no cover (no fcntl)
                raise self._busy(None) from None
            except OSError as exc:
                raise ConfigError(f"cannot write the sweep output --out {self.path.parent}: "
                                  f"{exc.strerror or type(exc).__name__}") from None
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    try:
                        rec = self._read(fd)
                    finally:
                        os.close(fd)
                    raise self._busy(rec) from None
                # the owner before us may have removed the file between our open and our
                # flock: then we hold a lock on a file nobody else can see; start again
                try:
                    same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            break
        self.stale = self._read(fd)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(self._record()).encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        """Give the directory up: the lock file goes, then the lock (in that order, so that
        a process that opened the old file finds it gone and starts again)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = None

    def __enter__(self) -> SweepLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
