"""One compiled kernel per loop, and their warm-up in parallel processes (warm.py).

The cold path runs in child processes with a cache directory of their own
(``NUMBA_CACHE_DIR``), so that it compiles from nothing without touching this checkout's
cache: the first child compiles two loops' kernels in two processes, the second finds
them cached, loads each one for its own loop (no collision between the copies of the
one loop body) and gives the same runs as this process.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.loops import LOOPS
from tiltalloc.alloc.simulator import integrator as I
from tiltalloc.alloc.simulator import warm_kernels

REPO = Path(__file__).resolve().parents[1]
LOOP_SCENARIOS = ("fl3", "gait", "fl4")  # one built-in scenario per loop
# the cold path compiles two loops' kernels (each ~20 s of CPU), one per process: two copies
# of the one loop body, enough to see them compiled side by side and each loaded for its own
# loop; the third would only add another 20 s of the same
COLD_SCENARIOS = ("gait", "fl4")

CHILD = r"""
import json, sys
import numpy as np
from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.simulator import integrator as I, warm_kernels
scs = [load_scenario(n) for n in sys.argv[1].split(",")]
info = warm_kernels(scs, closed_loop=False, processes=2)
out = {"cold": info.cold, "processes": info.processes, "runs": {}, "misses": {}}
for sc in scs:
    r = simulate(sc, "qp", duration=5.0)
    out["runs"][sc.name] = np.asarray(r.data)[-1].tolist()
    out["misses"][sc.name] = sum(I.kernels(sc.loop).run.stats.cache_misses.values())
print("OUT" + json.dumps(out))
"""


def _child(cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    p = subprocess.run([sys.executable, "-c", CHILD, ",".join(COLD_SCENARIOS)], env=env,
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("OUT"))
    return json.loads(line[3:])


def test_every_loop_has_its_own_kernel_and_cache_file():
    ks = [I.kernels(spec) for spec in LOOPS.values()]
    assert len({id(k.run) for k in ks}) == len(LOOPS)
    names = {k.run.py_func.__qualname__ for k in ks}
    assert names == {f"_run_{name}" for name in LOOPS}
    assert I.kernels(LOOPS["fl3"].code) is I.kernels(LOOPS["fl3"])  # made once


def test_warm_kernels_only_loads_what_is_cached():
    scs = [load_scenario(n) for n in LOOP_SCENARIOS]
    for sc in scs:
        simulate(sc, duration=0.05)  # compiled or loaded here, so cached on disk
    info = warm_kernels(scs, closed_loop=False, processes=2)
    assert info.cold == [] and info.processes == 1


@pytest.mark.slow
def test_cold_kernels_compile_in_parallel_and_load_for_their_own_loop(tmp_path):
    first = _child(tmp_path / "cache")
    assert sorted(first["cold"]) == sorted(f"run {load_scenario(n).loop.name}"
                                           for n in COLD_SCENARIOS)
    assert first["processes"] == 2
    second = _child(tmp_path / "cache")
    assert second["cold"] == []
    assert second["misses"] == {n: 0 for n in COLD_SCENARIOS}  # loaded, none compiled
    for n in COLD_SCENARIOS:
        here = np.asarray(simulate(n, "qp", duration=5.0).data)[-1]
        np.testing.assert_array_equal(np.asarray(second["runs"][n]), here)
        np.testing.assert_array_equal(np.asarray(first["runs"][n]), here)
