"""``tiltalloc report [--out FILE] [--quick]``: check the output path, build, say what was done."""

from __future__ import annotations

import os
import sys

from tiltalloc.alloc.errors import ConfigError, OutputError, TiltallocError
from tiltalloc.alloc.io import check_output_path as _check_writable

from .dates import source_date

__all__ = ["run_cli"]


def run_cli(args) -> int:
    """Write the PDF report; exit status 0, or raise ConfigError before any run on bad input.

    Parameters
    ----------
    args : argparse.Namespace
        With ``out`` (path) and ``quick`` (bool); ``no_progress`` optional.

    Returns
    -------
    int
    """
    if os.environ.get("SOURCE_DATE_EPOCH") == "":
        # empty means unset (as most tools read it)
        del os.environ["SOURCE_DATE_EPOCH"]
    # a bad SOURCE_DATE_EPOCH fails here, before the report's imports: they reach
    # numpy.f2py, which dies on it at import
    source_date()
    from .report import build_report  # deferred: numba, the whole toolkit

    out = args.out
    if os.path.isdir(out):
        raise ConfigError(f"cannot write {out}: it is a directory; give a file name "
                          "such as report.pdf")
    _check_writable(out)
    quiet = getattr(args, "quiet", False)
    try:
        build_report(out, quick=bool(args.quick),
                     progress=not getattr(args, "no_progress", False) and not quiet
                     and sys.stderr.isatty(), log=(lambda *a, **k: None) if quiet else print)
    except TiltallocError:
        raise
    except OSError as exc:  # a full disk, a quota: one line naming the file, not a traceback
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        raise OutputError(f"cannot write the report {out}: {exc.strerror or exc}{where}; the "
                          "old file, if any, is kept") from None
    return 0
