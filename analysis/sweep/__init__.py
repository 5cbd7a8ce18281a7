"""Parameter sweeps and Monte Carlo runs on Dask: ``tiltalloc sweep SPEC.toml``.

A *spec* names a base scenario, the allocators and axes over any ``--set`` key::

    scenario = "fl3"                  # built-in name or a path
    allocators = ["pinv", "nullspace"]
    duration = 100.0                  # optional, else the scenario's
    seed = 1
    samples = 0                       # random draws per grid point (0: grid only)
    [set]                             # fixed overrides, as --set
    "limits.omega_min" = 0.0
    [grid]
    "vehicle.mass" = [0.9, 1.0, 1.1]
    "controller.hold_gain" = { start = 0.5, stop = 2.0, num = 4 }
    [random]
    "initial.position" = { normal = [0.0, 1.0], offset = true }
    "plant.saturation" = { choice = ["clip", "clamp"] }

Runs = allocators x grid points x max(1, samples).  Run ``i`` is point ``p = i //
n_allocators`` with allocator ``i % n_allocators``; point ``p`` is grid point ``p //
S`` and draw ``k = p % S`` (``S = max(1, samples)``, grid axes in spec order, the last one
fastest).  Draw ``k`` comes from ``numpy.random.SeedSequence(seed, spawn_key=(k,))`` (the
k-th child of ``SeedSequence(seed).spawn``), axes drawn in spec order: it depends on the
seed and ``k`` only -- never on the workers or the batching -- and is the same at every
grid point and for every allocator (common random numbers: a difference between two
allocators or two grid points is not sampling noise).

Each run is reduced to one row: ``index``, ``point``, ``allocator``, every swept value (a
list-valued key as one column per component, ``initial.position[0]`` ...), every
deterministic metric of :func:`tiltalloc.analysis.metrics.compute_metrics` under its JSON name, the
integral of the squared error ``ise``, and ``verdict``, ``reason``, ``status``, ``error``.
Wall-clock numbers (allocation time, steps/s) are not in the rows and their timing is not
done.  A run that raises, or whose drawn value is out of the key's range, is a row with
verdict ``failed`` and the reason.

Rows go to a Parquet dataset under ``--out``: one file ``part-<first>-<last>.parquet`` per
completed batch (written to a hidden temporary name, then renamed, so a file is whole or
absent), beside ``_spec.toml`` (the spec as given), ``_sweep.json`` (the expanded spec,
run count and columns) and ``_versions.json``; ``pyarrow.parquet.read_table(DIR)`` reads
them all (files starting with ``_`` or ``.`` are not data).  ``resume=True`` reads the
``index`` column of the files present (each checked: a whole Parquet file with this
sweep's columns and indices, or the one line naming it) and runs only the missing indices,
so no row is written twice.  One process writes a directory at a time: the sweep holds
``_lock`` (an exclusive ``flock``, with its pid, host and start) from before the first check
to the end, and a second sweep on the same ``--out`` exits 2 naming the owner; a lock left
by a process that died is taken over with a warning (:mod:`.owner`).  An ``--out`` that
holds files which are not a sweep's, a symbolic link or a file is refused before any run.
The driver holds only the batches in flight: memory is flat in
the number of runs.

Engine (:mod:`tiltalloc.alloc.engine`, shared with ``compare``, the report and the
testing battery): by default an embedded Dask ``LocalCluster`` with one single-threaded
worker process per core (``workers``); or an existing cluster at
``scheduler="tcp://HOST:PORT"``.  Work whose estimated compute time is below
:data:`IN_PROCESS_SECONDS` runs in this process instead, because starting a cluster and
loading the kernels in each worker costs about that much (``scheduler="inprocess"`` or
``"local"`` forces the choice).  Runs are batched into tasks of about
:data:`BATCH_SECONDS` (the scheduler costs about 1 ms per task).  The numba kernels are
compiled (or loaded) once in this process before any worker starts, because concurrent
cache writes crash (numba #4807); on an external cluster one warm-up task runs on one
worker before the others get work.  A worker that dies has its batches re-run by the
scheduler (up to ``distributed.scheduler.allowed-failures`` times); Ctrl-C or SIGTERM
cancels what is in flight, ends the workers and keeps every file written.

One job per module: :mod:`.spec` (the spec), :mod:`.plan` (index -> row, in the workers),
:mod:`.store` (the Parquet directory), :mod:`.result` (:class:`Sweep` and its plot),
:mod:`.owner` (the lock, whose files), :mod:`.runner` (:func:`sweep`), :mod:`.cli`
(``tiltalloc sweep``).
"""

from tiltalloc.alloc.engine import CONNECT_TIMEOUT, LOCAL_CLUSTER_CONFIG, default_workers, execute

from .cli import run_cli
from .plan import ROW_METRICS, WALL_CLOCK_METRICS
from .result import Sweep
from .runner import BATCH_SECONDS, IN_PROCESS_SECONDS, sweep
from .spec import SPEC_KEYS, GridAxis, RandomAxis, SweepSpec, load_spec

__all__ = ["SweepSpec", "GridAxis", "RandomAxis", "Sweep", "load_spec", "sweep", "execute",
           "run_cli", "ROW_METRICS", "WALL_CLOCK_METRICS", "IN_PROCESS_SECONDS",
           "BATCH_SECONDS", "LOCAL_CLUSTER_CONFIG", "CONNECT_TIMEOUT", "SPEC_KEYS",
           "default_workers"]
