"""``tiltalloc sweep SPEC.toml``: run the sweep, print its summary."""

from __future__ import annotations

import sys

from .runner import Interrupted, sweep

__all__ = ["run_cli"]


def run_cli(args) -> int:
    """``tiltalloc sweep``: 0 when every row is written, 1 when batches are missing.

    The progress bar is drawn only on a terminal (a bar redrawn into a log file is noise).

    An interrupt (SIGINT, or SIGTERM, which the CLI turns into one) prints the summary of
    what was written, then propagates: the engine has ended the workers already.
    """
    try:
        res = sweep(args.spec, args.out, scheduler=args.scheduler, workers=args.workers,
                    resume=args.resume, batch_size=args.batch_size,
                    progress=not args.no_progress and sys.stderr.isatty(), plot=args.plot)
    except Interrupted as exc:
        print(exc.sweep.summary())
        raise KeyboardInterrupt from None
    print(res.summary())
    if args.plot:
        print(f"wrote {args.plot}")
    return 0 if res.complete else 1
