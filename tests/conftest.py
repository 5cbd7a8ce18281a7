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

import contextlib
import os
import shlex
import sys
from importlib.util import find_spec
from pathlib import Path

import matplotlib
import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = "tiltalloc.pytest_plugin"

sys.path[:] = [p for p in sys.path if Path(p or os.curdir).resolve() != ROOT]
os.environ["PYTHONSAFEPATH"] = "1"

if find_spec("tiltalloc") is None or find_spec("tiltalloc.alloc") is None:
    sys.exit("tiltalloc is not installed: install the package first: pip install -e .")

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

pytest_plugins = ["pytester"]

#: one built-in scenario per loop: what the session warm-up compiles
WARM_SCENARIOS = ("fl3", "gait", "fl4", "tiltrotor")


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


def pytest_configure(config):
    """Under xdist (``-n``), in the controller before it starts the workers: compile (or
    load) every built-in loop's kernels once, in parallel processes, so that the workers
    load them from numba's disk cache instead of each compiling the same kernels (cold, the
    six took 140 s of wall time in two processes on the loaded 2-core machine).  Without
    xdist one process compiles what its tests need, when they need it: a run of one file,
    or the packaging tests' runs in fresh installs, compile nothing more.  Never for
    ``--collect-only`` (nothing runs), nor in a worker (``workerinput``)."""
    if hasattr(config, "workerinput"):
        # a worker parses only the command line (``-n``), not the scheduling chosen below:
        # it sends its tests' groups when the controller says it schedules by group
        if config.workerinput.get("tiltalloc_loadgroup"):
            config.option.loadgroup = True
        return
    if config.option.collectonly:
        return
    dist = getattr(config.option, "dist", "no")  # "no": xdist absent, or not distributing
    if dist == "no":
        return
    if dist == "load":
        # -n's default scheduling, made group-aware: tests marked xdist_group (the signal
        # tests, modules sharing an expensive module-scoped fixture) run on one worker,
        # the rest are balanced test by test as before
        config.option.dist = "loadgroup"
    from tiltalloc.alloc import engine as E
    from tiltalloc.alloc import load_scenario
    from tiltalloc.alloc.simulator import warm_kernels

    # a kernel that does not compile fails the tests that use it, each saying why
    with contextlib.suppress(Exception), E.Engine(E.PROCESSES, workers=1) as eng:
        # the m x n allocation API's kernel (142 s of CPU cold, measured) and the 3-D
        # realism run in a process of their own beside the loops': else the first test of
        # each worker to call one compiled it, both at once
        side = [eng.submit(_warm_allocation_api)] if E.forks() else []
        warm_kernels([load_scenario(n) for n in WARM_SCENARIOS], closed_loop=True)
        eng.gather(side)


def _warm_allocation_api() -> None:
    """Compile (or load) the kernel behind ``tiltalloc.allocate`` and ``allocate_many``,
    then the 3-D loop's realism run (a compiled copy of its own, which the loops' warm-up
    does not reach: a run with every realism key off never calls it)."""
    import numpy as np

    import tiltalloc
    from tiltalloc.alloc import load_scenario, simulate

    B = np.array([[1.0, 0.5, 0.0, -0.5], [0.0, 1.0, 1.0, 0.2]])
    tiltalloc.allocate(B, np.ones(2), -np.ones(4), np.ones(4))
    sc = load_scenario("tiltrotor", ["motor.time_constant=0.02"])
    simulate(sc, "pinv", duration=2.0 * float(sc.get("sim.dt")))


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """xdist's controller, per worker: tell it whether tests are scheduled by group."""
    node.workerinput["tiltalloc_loadgroup"] = node.config.getvalue("dist") == "loadgroup"


@pytest.fixture
def run_cli(capsys):
    """``run_cli(*args)`` runs ``tiltalloc.cli.main(args)`` in this process and returns
    ``(exit status, stdout, stderr)``: the CLI without a new interpreter (each re-imports
    numba and the kernels, 2-3 s).  argparse's ``SystemExit`` becomes its status; any other
    exception (a traceback) fails the test.  Tests of signals, imports, start-up and process
    exit start a process instead."""
    from tiltalloc.cli import main

    def run(*args) -> tuple[int, str, str]:
        capsys.readouterr()  # what the test printed before is not the command's
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:  # argparse: --help, a usage error
            rc = 0 if exc.code is None else exc.code
        out, err = capsys.readouterr()
        return rc, out, err

    return run
