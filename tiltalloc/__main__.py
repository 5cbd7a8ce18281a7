"""``python -m tiltalloc``: the command line."""

from tiltalloc.cli import run

run()
