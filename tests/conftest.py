"""The suite runs against the installed tiltalloc (``pip install -e .`` or ``pip install .``).

``python -m pytest`` puts the working directory first on ``sys.path``; from the repository's
root that makes the source folder ``tiltalloc/`` shadow the installed package, and there
``tiltalloc.alloc`` does not exist (``alloc/`` becomes ``tiltalloc.alloc`` only through the
install's package-dir mapping).  So the root comes off ``sys.path`` before anything imports
tiltalloc, and stays off: no test can import a second copy (``alloc`` beside
``tiltalloc.alloc``).  For the same reason pyproject's ``addopts`` blocks the plugin's entry
point (pytest would import it, and tiltalloc with it, before this file runs); it is loaded
below, from the installed package (a ``-p no:tiltalloc.pytest_plugin`` of the caller's own
still disables it).  Child processes get ``PYTHONSAFEPATH=1``: a
``python -m tiltalloc`` started with ``cwd`` at the root must not find the source folder
either.
"""

import os
import shlex
import sys
from importlib.util import find_spec
from pathlib import Path

import matplotlib

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = "tiltalloc.pytest_plugin"

sys.path[:] = [p for p in sys.path if Path(p or os.curdir).resolve() != ROOT]
os.environ["PYTHONSAFEPATH"] = "1"

if find_spec("tiltalloc") is None or find_spec("tiltalloc.alloc") is None:
    sys.exit("tiltalloc is not installed: install the package first: pip install -e .")

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

pytest_plugins = ["pytester"]


def _blocked_by_the_user(config) -> bool:
    """A ``-p no:tiltalloc.pytest_plugin`` of the caller's own (not pyproject's addopts)."""
    args = [*config.invocation_params.args, *shlex.split(os.environ.get("PYTEST_ADDOPTS", ""))]
    args = [str(a) for a in args]
    joined = [a + b if a == "-p" else a for a, b in zip(args, [*args[1:], ""], strict=True)]
    return f"-pno:{PLUGIN}" in joined


def pytest_addhooks(pluginmanager):
    """Load the plugin (fixtures, ``--tiltalloc-allocator``) that ``addopts`` blocked, unless
    the caller blocked it too: called when this file registers, before the command line is
    parsed, so the plugin's option is known (``unblock``: pluggy 1.4, pytest 8.1)."""
    if not _blocked_by_the_user(pluginmanager.get_plugin("pytestconfig")):
        pluginmanager.unblock(PLUGIN)
        pluginmanager.import_plugin(PLUGIN)
