"""The one engine for parallel work: where tasks run, how many workers, how they end.

Every parallel job of tiltalloc goes through here -- ``compare``, ``sweep``, the report's
runs, analyses and figures, the testing battery's random starts and the kernels' warm-up.
It is generic (it runs importable functions on argument tuples and knows nothing of
scenarios or metrics), so it sits in the lowest layer, below every user, and the warm-up in
:mod:`tiltalloc.alloc.simulator.warm` can use it too.

Where work runs (``scheduler``, the same words as ``tiltalloc sweep --scheduler``):

``"inprocess"``
    This process, one task after the other (a future is done when :meth:`Engine.submit`
    returns).
``"processes"``
    A pool of processes forked from this one (:class:`concurrent.futures.ProcessPoolExecutor`).
    They start in milliseconds and inherit what this process imported and loaded -- the
    compiled kernels above all -- so it suits jobs of a few seconds to a minute (the
    report, the warm-up).  Fork only (Linux, macOS); elsewhere this process runs the work.
``"local"``
    An embedded Dask ``LocalCluster`` of single-threaded worker processes (spawned: each
    imports and loads the kernels itself, about 5 s; a worker that dies has its tasks
    re-run).  For sweeps and comparisons long enough to pay for it.
``"tcp://HOST:PORT"``
    An existing Dask scheduler (its workers are not ours: they are never ended here).

Worker policy (:func:`default_workers`, :func:`worker_setup`): one worker per core this
process may use, at most one per task; each worker single-threaded, its BLAS on one thread
(the workers already fill the cores: BLAS threads on the small matrices only competed
with them, 10 % more CPU for the same work, measured).

Interrupt policy: an interrupt is the parent's to handle.  A worker ignores SIGINT (a
Ctrl-C on a terminal reaches the whole process group; the parent decides) and dies at once
on SIGTERM (default action).  When the parent is interrupted -- a ``KeyboardInterrupt``
(the CLI turns SIGTERM into one too) or any exception inside ``with Engine(...)`` -- the
engine cancels what is in flight and ends its own workers at once: the pool's processes
and the LocalCluster's worker processes are killed (they hold no output: results come back
to the parent, which writes every file atomically), then the pool is reaped and the
cluster closed in order (client, then cluster) with its logs at CRITICAL, so that nothing
prints a traceback.  Nothing else is needed to leave no process behind.  Two details make
it hold under load: a worker is born with SIGINT blocked (the engine forks or starts the
cluster from a thread that blocks it), so that not even a Ctrl-C during its start-up
reaches it; and no wait of the main thread sleeps longer than 0.1 s, because a signal may
land in another thread and its handler runs only when the main thread next runs.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import itertools
import logging
import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable
from multiprocessing import resource_tracker
from typing import Any
from urllib.parse import urlsplit

from threadpoolctl import threadpool_limits
from tqdm import tqdm

from .errors import ConfigError

__all__ = ["Engine", "execute", "default_workers", "worker_setup", "check_scheduler",
           "dask_setup", "placement", "forks", "INPROCESS", "PROCESSES", "LOCAL",
           "CONNECT_TIMEOUT", "LOCAL_CLUSTER_CONFIG", "IN_PROCESS_SECONDS"]

INPROCESS = "inprocess"
PROCESSES = "processes"
LOCAL = "local"
_SIGNALS = {signal.SIGINT, signal.SIGTERM}
#: estimated compute time [s] under which work runs in this process: starting a LocalCluster
#: of two workers and loading the kernels in each took about 5 s on a 2-core machine
IN_PROCESS_SECONDS = 5.0
#: time [s] allowed to reach an external scheduler
CONNECT_TIMEOUT = 10.0
#: time [s] a normal (not interrupted) close of a cluster may take, and an interrupted one
#: (its workers killed already: a cluster cut short in its start waits for this)
_CLOSE_TIMEOUT = 5.0
_ABORT_TIMEOUT = 0.3
#: the longest the main thread sleeps in a wait [s].  A signal may be delivered to any
#: thread that does not block it; its Python handler runs in the main thread only when that
#: thread next runs, so every wait here wakes this often to let it (and ends within 2 s)
_POLL = 0.1

#: Dask settings of the embedded LocalCluster.  No dashboard, so no use for the workers'
#: statistical profiler (a thread that samples the task's stack every 10 ms).  The nanny's
#: default ``MALLOC_TRIM_THRESHOLD_=65536`` is unset: setting it switches off glibc's
#: dynamic mmap threshold, so every state history (> 128 KiB) is mmapped and unmapped again,
#: page faults included -- measured at +13 % CPU per run (benchmarks/bench_sweep.py).  Each
#: worker runs :func:`dask_setup` (this module as its preload): the worker policy.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


def default_workers(n_tasks: int | None = None) -> int:
    """Worker processes: one per core this process may use, at most one per task."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores if n_tasks is None else min(cores, n_tasks))


def placement(scheduler: str | None, seconds: float, workers: int | None = None) -> str:
    """Where work of an estimated ``seconds`` of compute runs when the caller names no
    ``scheduler``: in this process with one worker or below :data:`IN_PROCESS_SECONDS`
    (a cluster costs about that much to start), else a LocalCluster.  A named scheduler
    is kept."""
    if scheduler is not None:
        return scheduler
    if workers == 1 or seconds < IN_PROCESS_SECONDS:
        return INPROCESS
    return LOCAL


def worker_setup() -> None:
    """The worker policy, run first in every worker process: SIGINT ignored, SIGTERM at its
    default action (see the module docstring), BLAS on one thread.

    A worker starts with SIGINT blocked (a forked one with SIGTERM too: it inherits this
    process's handlers), because the engine blocks them in the thread that forks or spawns
    it, so that no Ctrl-C reaches it before this: a SIGINT that came meanwhile is dropped,
    a SIGTERM ends it now."""
    with contextlib.suppress(ValueError, OSError):  # not the main thread
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)
    try:
        threadpool_limits(limits=1)
    except Exception:  # noqa: BLE001 - a speed setting; the work is the same without it
        pass


def dask_setup(worker: Any = None) -> None:
    """Dask's preload hook: :func:`worker_setup` in each LocalCluster worker."""
    worker_setup()


def check_scheduler(scheduler: str | None) -> None:
    """Check a ``scheduler`` value: ``inprocess``, ``local``, ``processes`` or
    ``tcp://HOST:PORT`` that accepts a TCP connection within :data:`CONNECT_TIMEOUT`
    (retrying: a scheduler may be starting).

    Raises
    ------
    tiltalloc.alloc.errors.ConfigError
        One line naming the value and what is accepted, or why the scheduler is unreachable.
    """
    if scheduler is None or scheduler in (INPROCESS, LOCAL, PROCESSES):
        return
    u = urlsplit(str(scheduler))
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme not in ("tcp", "tls") or not u.hostname or not port:
        raise ConfigError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT, local or "
                          "inprocess")
    deadline = time.monotonic() + CONNECT_TIMEOUT
    why = ""
    while True:
        try:
            with socket.create_connection((u.hostname, port),
                                          timeout=max(0.1, deadline - time.monotonic())) as c:
                if u.scheme == "tcp":
                    _check_speaks_dask(c, scheduler)
                return
        except OSError as exc:
            why = exc.strerror or type(exc).__name__
        if time.monotonic() >= deadline:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler} within "
                              f"{CONNECT_TIMEOUT:g} s ({why}); start one with `dask "
                              "scheduler` and `dask worker ADDRESS`, or omit --scheduler "
                              "for a local cluster")
        time.sleep(0.2)


#: s: how long a tcp:// scheduler has to send its handshake's first bytes
HANDSHAKE_TIMEOUT = 3.0


def _check_speaks_dask(conn: socket.socket, scheduler: str) -> None:
    """A Dask scheduler writes its handshake as soon as a connection opens, a message whose
    first 8 bytes are its length (little-endian, a few hundred bytes).  Anything else there
    (an HTTP server waits for a request; another service sends its own banner) would make
    the Dask client hang, or read a banner as a length and allocate gigabytes."""
    conn.settimeout(HANDSHAKE_TIMEOUT)
    head = b""
    try:
        while len(head) < 8:
            chunk = conn.recv(8 - len(head))
            if not chunk:
                break
            head += chunk
    except TimeoutError:
        pass
    size = int.from_bytes(head, "little") if len(head) == 8 else -1
    if not 0 < size < 2**20:
        what = ("sent nothing" if not head else "sent something else")
        raise ConfigError(f"--scheduler {scheduler}: the service there {what} within "
                          f"{HANDSHAKE_TIMEOUT:g} s where a Dask scheduler sends its handshake; "
                          "give the address of a `dask scheduler`, or omit --scheduler for a "
                          "local cluster")


def forks() -> bool:
    """Whether ``"processes"`` can fork here (else it runs the work in this process)."""
    return "fork" in mp.get_all_start_methods()


class Engine:
    """Workers to run tasks on (see the module docstring); a context manager that ends
    them on the way out -- at once when the block raises.

    Parameters
    ----------
    scheduler : str
        ``"inprocess"``, ``"processes"``, ``"local"`` or ``"tcp://HOST:PORT"``.
    workers : int, optional
        Worker processes of a pool or LocalCluster (default :func:`default_workers`).

    Attributes
    ----------
    where : str
        Where the work runs, for a summary line.
    """

    def __init__(self, scheduler: str = INPROCESS, workers: int | None = None):
        self.scheduler = scheduler
        self.workers = max(1, int(workers)) if workers else default_workers()
        self._pool: cf.ProcessPoolExecutor | None = None
        self._client = None
        self._cluster = None
        self._before: tuple[set, set] | None = None
        if scheduler == PROCESSES and not forks():  # pragma: no cover
            scheduler = self.scheduler = INPROCESS
        if scheduler == INPROCESS:
            self.kind, self.where = INPROCESS, "this process"
        elif scheduler == PROCESSES:
            self.kind = PROCESSES
            self.where = f"{self.workers} forked worker processes"
            self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("fork"),
                                                initializer=worker_setup)
        else:
            self.kind = "dask"
            self._start_dask(None if scheduler == LOCAL else scheduler)

    # -- Dask ------------------------------------------------------------------------------

    def _start_dask(self, address: str | None) -> None:
        from distributed import Client, LocalCluster  # deferred: Dask takes ~1 s to import

        for name in ("distributed", "tornado"):  # the cluster's chatter stays off the terminal
            logging.getLogger(name).setLevel(logging.ERROR)
        if address is None:
            # deferred (Dask): only a local cluster needs them
            import dask
            from distributed.deploy.spec import SpecCluster

            # what the cluster starts, known even when an interrupt cuts its start short
            self._before = (set(mp.active_children()), set(SpecCluster._instances))
            started: dict[str, Any] = {}

            def start() -> None:
                # in a thread that never takes SIGINT: the threads Dask starts from it
                # inherit its signal mask, and through fork and exec so do the worker
                # processes they spawn -- a Ctrl-C meant for the parent cannot reach a
                # worker before its preload ignores SIGINT (no traceback).  SIGTERM stays
                # deliverable: it ends a starting worker quietly (no Python handler yet)
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    with dask.config.set(LOCAL_CLUSTER_CONFIG):
                        # dashboard off; the scheduler's small HTTP server (health,
                        # metrics) on a free port, not on 8787 where another cluster may
                        # sit and warn
                        cluster = LocalCluster(
                            n_workers=self.workers, threads_per_worker=1, processes=True,
                            dashboard_address=None,
                            scheduler_kwargs={"dashboard_address": ":0"},
                            preload=[__name__],
                            # CRITICAL, not ERROR: a worker whose heartbeat meets the
                            # scheduler already closed (an interrupt, under load) logs an
                            # ERROR with a traceback; what matters (a task that failed, a
                            # worker lost for good) reaches the caller through the futures
                            silence_logs=logging.CRITICAL)
                    started["cluster"] = cluster
                    started["client"] = Client(cluster)
                except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
                    started["error"] = exc

            # started here, not by the first spawn in Dask's thread: its launch unblocks
            # SIGINT and SIGTERM in the launching thread, and the workers spawned after it
            # would take a Ctrl-C while Python starts (a traceback)
            resource_tracker.ensure_running()
            thread = threading.Thread(target=start, name="tiltalloc-engine-start",
                                      daemon=True)
            try:
                thread.start()
                while thread.is_alive():  # an interrupt here leaves the start half done
                    thread.join(_POLL)
                self._cluster = started.get("cluster")
                self._client = started.get("client")
                if "error" in started:
                    raise started["error"]
            except BaseException:
                self._abort_dask()
                raise
            self.where = f"a local cluster of {self.workers} worker processes"
            return
        try:
            self._client = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {address} within "
                              f"{CONNECT_TIMEOUT:g} s ({type(exc).__name__}); start one with "
                              "`dask scheduler` and `dask worker ADDRESS`, or omit "
                              "--scheduler for a local cluster") from None
        n = len(self._client.scheduler_info(n_workers=-1).get("workers", {}))
        if n == 0:
            print(f"tiltalloc: the cluster at {address} has no workers yet; waiting for "
                  "them (start some with `dask worker ADDRESS`)", file=sys.stderr)
        self.where = f"the cluster at {address} ({n} workers at the start)"

    @property
    def client(self):
        """The Dask client (``None`` unless the work runs on Dask)."""
        return self._client

    def _abort_dask(self) -> None:
        """End our LocalCluster at once, even half started: its worker processes killed
        (a nanny told first not to restart its worker), then the client and the cluster
        closed, the dead workers reaped; an external cluster only loses its client."""
        logging.getLogger("asyncio").setLevel(logging.CRITICAL)  # "never retrieved"
        before = self._before
        if before is None:
            self._close_dask(_ABORT_TIMEOUT)
            return
        from distributed.deploy.spec import SpecCluster  # deferred: Dask, loaded by now

        clusters = set(SpecCluster._instances) - before[1]
        for cl in clusters:
            for nanny in list(getattr(cl, "workers", {}).values()):
                with contextlib.suppress(Exception):
                    nanny.close_gracefully()  # a worker that dies now is not restarted
        killed: dict[Any, None] = {}

        def kill_new() -> None:
            for p in mp.active_children():
                if p not in before[0] and p not in killed:
                    killed[p] = None
                    with contextlib.suppress(Exception):
                        p.kill()

        kill_new()
        if self._cluster is None and clusters:
            self._cluster = next(iter(clusters))
        self._close_dask(_ABORT_TIMEOUT)
        for cl in clusters:  # closed, or too broken to close: not again at exit
            SpecCluster._instances.discard(cl)
        # a worker whose spawn was under way meanwhile appears only now: a few rounds, so
        # that none outlives this (each join also reaps: no zombie left to an adopter)
        deadline = time.monotonic() + 1.0
        for _ in range(3):
            kill_new()
            for p in killed:
                with contextlib.suppress(Exception):
                    p.join(max(0.0, deadline - time.monotonic()))
            time.sleep(0.02)
        kill_new()

    def _close_dask(self, timeout: float, interruptible: bool = False) -> None:
        """Close the client, then the cluster.  ``interruptible``: an interrupt meanwhile
        propagates (the caller aborts), with what is not closed yet still held."""
        caught = (Exception,) if interruptible else (BaseException,)
        if self._client is not None:
            with contextlib.suppress(*caught):
                self._client.close(timeout=timeout)
            self._client = None
        if self._cluster is not None:
            with contextlib.suppress(*caught):
                self._cluster.close(timeout=timeout)
            self._cluster = None

    # -- tasks -----------------------------------------------------------------------------

    def submit(self, fn: Callable, *args: Any):
        """Start ``fn(*args)``; a future (``.result()``, ``.done()``).  In process the call
        runs now, and its exception is in the future."""
        if self.kind == INPROCESS:
            fut: cf.Future = cf.Future()
            try:
                fut.set_result(fn(*args))
            except Exception as exc:  # noqa: BLE001 - delivered through the future
                fut.set_exception(exc)
            return fut
        if self.kind == PROCESSES:
            # the pool forks its workers in this call: with the signals blocked meanwhile,
            # a worker cannot run this process's handlers before worker_setup (the parent
            # gets any signal that came as soon as the call returns)
            old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
            try:
                return self._pool.submit(fn, *args)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
        return self._client.submit(fn, *args, pure=False)

    def wait(self, futures: Iterable[Any]) -> set:
        """Block until at least one of ``futures`` is done; the done ones."""
        futures = list(futures)
        while True:
            if self.kind == "dask":
                from distributed import wait  # deferred: Dask, loaded by now

                try:
                    done = wait(futures, timeout=_POLL, return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    done = ()
            else:
                done = cf.wait(futures, timeout=_POLL, return_when=cf.FIRST_COMPLETED).done
            if done or not futures:
                return set(done)

    def gather(self, futures: Iterable[Any]) -> list:
        """The results of ``futures``, in order, once all are done (an exception raised
        by a task is raised here)."""
        futures = list(futures)
        pending = set(futures)
        while pending:
            pending -= self.wait(pending)
        return [f.result() for f in futures]

    def cancel(self, futures: Iterable[Any]) -> None:
        futures = list(futures)
        with contextlib.suppress(Exception):
            if self.kind == "dask":
                self._client.cancel(futures)
            else:
                for f in futures:
                    f.cancel()

    # -- the end ---------------------------------------------------------------------------

    def close(self, abort: bool = False) -> None:
        """End the workers: wait for them (``abort=False``) or kill them now (``abort``).
        An external cluster's workers are left running; only the client closes."""
        # An interrupt during a normal close (the work done, the workers ending: the
        # shutdown phase) ends them as one during the work does: killed at once, quietly,
        # and the interrupt goes on (swallowed here, it left a cluster closing for seconds
        # and its tasks' "never retrieved" lines on the terminal)
        if self._pool is not None:
            pool, self._pool = self._pool, None
            procs = list((getattr(pool, "_processes", None) or {}).values())
            if not abort:
                try:
                    pool.shutdown(wait=True)
                    return
                except BaseException:
                    self._kill_pool(pool, procs)
                    raise
            self._kill_pool(pool, procs)
        elif self.kind == "dask":
            if abort:
                self._abort_dask()
                return
            try:
                self._close_dask(_CLOSE_TIMEOUT, interruptible=True)
            except BaseException:
                self._abort_dask()
                raise

    @staticmethod
    def _kill_pool(pool: cf.ProcessPoolExecutor, procs: list) -> None:
        """Kill and reap a pool's worker processes (``procs``: listed before its shutdown,
        which forgets them)."""
        with contextlib.suppress(Exception):
            pool.shutdown(wait=False, cancel_futures=True)
        procs = procs or list((getattr(pool, "_processes", None) or {}).values())
        for p in procs:
            with contextlib.suppress(Exception):
                p.kill()
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(2.0)

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(abort=exc_type is not None)
        return False


def execute(fn: Callable, tasks: Iterable[tuple], on_result: Callable[[tuple, Any], int], *,
            scheduler: str | None = None, workers: int | None = None,
            in_process: bool = False, window: int | None = None,
            on_error: Callable[[tuple, BaseException], int] | None = None,
            total: int | None = None, initial: int = 0, progress: bool = False,
            desc: str = "runs", meanwhile: Callable[[], Any] | None = None,
            warm: Callable[[Any], Any] | None = None) -> str:
    """Run ``fn(*task)`` for each task on an :class:`Engine`, handing results back as they
    come.

    Parameters
    ----------
    fn : callable
        Importable (by reference) in the workers.
    tasks : iterable of tuple
        Arguments of each call, taken as places in the window free up.
    on_result : callable
        ``on_result(task, result) -> runs done``, called in this process as each task
        completes (in completion order).
    scheduler : str, optional
        See :class:`Engine`; default ``"local"`` (``"inprocess"`` with ``in_process``).
    workers : int, optional
        Worker processes (default :func:`default_workers`).
    in_process : bool
        Run here, one task after another (the same as ``scheduler="inprocess"``).
    window : int, optional
        Tasks in flight at once (default: all submitted at once); the rest wait, so that
        the driver's memory does not grow with the number of tasks.
    on_error : callable, optional
        ``on_error(task, exception) -> runs done`` for a task that failed for good (e.g.
        its workers kept dying: ``KilledWorker``); default: raise.
    total, initial, progress, desc : progress bar (runs, runs/s and the ETA, on stderr).
    meanwhile : callable, optional
        Other work overlapped with the tasks: called first when in process, else in a
        thread of this process while the workers start and run; its exceptions propagate.
    warm : callable, optional
        ``warm(client)`` before any task of an external cluster (kernel cache).

    Returns
    -------
    str
        Where the work ran (for the summary line).
    """
    if in_process:
        scheduler = INPROCESS
    elif scheduler is None:
        scheduler = LOCAL
    if total is None:
        total = len(tasks)  # type: ignore[arg-type]
    bar = tqdm(total=total, initial=initial, desc=desc,
               unit="run", disable=not progress, leave=False, smoothing=0.1)

    def take(t, fut) -> None:
        try:
            res = fut.result()
        except Exception as exc:
            if on_error is None:
                raise
            bar.update(on_error(t, exc))
        else:
            bar.update(on_result(t, res))

    try:
        if scheduler == INPROCESS:
            if meanwhile is not None:
                meanwhile()
            eng = Engine(INPROCESS)
            for t in tasks:
                take(t, eng.submit(fn, *t))
            return eng.where
        # the overlapped work starts now, beside the workers' start-up (seconds)
        side: dict[str, Any] = {}

        def side_work():
            try:
                meanwhile()
            except BaseException as exc:  # noqa: BLE001 - re-raised in this thread below
                side["error"] = exc

        thread = None
        if meanwhile is not None:
            thread = threading.Thread(target=side_work, name="tiltalloc-meanwhile",
                                      daemon=True)
            thread.start()
        with Engine(scheduler, workers) as eng:
            if warm is not None and eng.client is not None and scheduler != LOCAL:
                warm(eng.client)
            todo = iter(tasks)
            win = sys.maxsize if window is None else max(1, window)
            flight = {eng.submit(fn, *t): t for t in itertools.islice(todo, win)}
            try:
                while flight:
                    for fut in eng.wait(flight):
                        take(flight.pop(fut), fut)
                        nxt = next(todo, None)
                        if nxt is not None:
                            flight[eng.submit(fn, *nxt)] = nxt
            except BaseException:
                eng.cancel(flight)
                raise
            if thread is not None:
                while thread.is_alive():
                    thread.join(_POLL)
                if "error" in side:
                    raise side["error"]
            return eng.where
    finally:
        bar.close()
