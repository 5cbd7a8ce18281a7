"""``python -m tiltalloc``: the command line."""

import sys

from tiltalloc.cli import main

sys.exit(main())
