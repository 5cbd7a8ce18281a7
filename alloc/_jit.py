"""The decorator of the simulator's hot path.

``_nrt=False`` turns off numba's reference counting inside these kernels.  They never
allocate (every array is passed in), and with counting on, each small helper that takes an
array and branches pays two atomic operations per call -- measured here at ~14 ns a call,
which made up most of an ode3 step.  ``error_model="numpy"`` drops the zero-division checks
(the kernels test their denominators themselves).

The compiled kernels are cached on disk (``cache=True``): next to the sources when that
directory is writable, else in ``NUMBA_CACHE_DIR`` or the user's cache directory.  When
none of them can be written (a read-only install used by an account without a home), numba
refuses to cache at all ("no locator available"); then the kernels are cached in a private
directory under the system's temporary directory, with one warning line, and if even that
fails they are compiled in memory, uncached.  Importing the toolkit never fails on it.
"""

import os
import sys
import tempfile

from numba import njit
from numba.core import config as _numba_config

__all__ = ["hot", "inlined", "pending_warnings", "DEFER_ENV"]

_OPTIONS = dict(error_model="numpy", _nrt=False)
_state = {"fallback": None, "warned": False}


def _private_cache_dir() -> str | None:
    """A cache directory owned by this user only (a shared /tmp path another user made could
    feed us pickled code), or None."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = os.path.join(tempfile.gettempdir(), f"tiltalloc-numba-{uid}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
        if (not os.path.isdir(path) or os.path.islink(path) or st.st_uid != uid
                or st.st_mode & 0o077):
            path = tempfile.mkdtemp(prefix="tiltalloc-numba-")
        probe = tempfile.TemporaryFile(dir=path)
        probe.close()
        return path
    except OSError:
        return None


#: set by the command line: warnings wait in :func:`pending_warnings` until the command has
#: done its work, so that a bad-input error stays the one line it promises
DEFER_ENV = "TILTALLOC_DEFER_WARNINGS"
_pending: list[str] = []


def _warn(text: str) -> None:
    if not _state["warned"]:
        _state["warned"] = True
        line = f"tiltalloc: warning: {text}"
        if os.environ.get(DEFER_ENV):
            _pending.append(line)
        else:
            print(line, file=sys.stderr)


def pending_warnings() -> list[str]:
    """The warning lines held back (see :data:`DEFER_ENV`), emptied."""
    out = list(_pending)
    _pending.clear()
    return out


def hot(fn):
    return _jit(fn, _OPTIONS)


def inlined(fn):
    """A hot-path piece that numba inlines into its caller (at numba IR level).

    Each loop/allocator piece takes a dozen arrays; a real call passes every one as an
    expanded struct, which cost more than the arithmetic inside.  Inlining them lets the
    compiled loop run as one function, as a hand-written kernel would.
    """
    return _jit(fn, {**_OPTIONS, "inline": "always"})


def _jit(fn, options):
    """``njit(cache=True)``, or the fallbacks of the module docstring."""
    if _state["fallback"] != "uncached":
        try:
            return njit(cache=True, **options)(fn)
        except RuntimeError as exc:
            if "no locator available" not in str(exc):
                raise
        if _state["fallback"] is None:
            path = _private_cache_dir()
            if path is not None:
                _numba_config.CACHE_DIR = path
                os.environ["NUMBA_CACHE_DIR"] = path  # worker processes find it too
                _state["fallback"] = "private"
                _warn("no writable numba cache directory (the package's, NUMBA_CACHE_DIR "
                      f"or the user's); caching compiled kernels in {path}")
                try:
                    return njit(cache=True, **options)(fn)
                except RuntimeError:
                    pass
        _state["fallback"] = "uncached"
        _warn("no writable numba cache directory; compiling the kernels in memory (slow "
              "start); set NUMBA_CACHE_DIR to a writable directory to cache them")
    return njit(cache=False, **options)(fn)
