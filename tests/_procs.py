"""Helpers for the tests that start processes and signal them (not a test module)."""

from __future__ import annotations

import signal


def default_signals() -> None:
    """SIGINT and SIGTERM at their default action: a child's ``preexec_fn``, whatever this
    process inherited (a suite run under ``nohup`` or ``cmd &`` ignores SIGINT, and a
    command rightly keeps an inherited ignore)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)
