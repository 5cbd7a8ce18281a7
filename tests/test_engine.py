"""The engine (issue 19, item 2): one place for parallel work, its worker and interrupt
policies."""

from __future__ import annotations

import contextlib
import os
import signal
import time

import pytest

from tiltalloc.alloc import engine as E
from tiltalloc.alloc.errors import ConfigError


def _square(x: int) -> int:
    return x * x


def _fail(x: int) -> int:
    raise ValueError(f"bad {x}")


def _pid_and_signals(_: int) -> tuple[int, object, object, int]:
    from threadpoolctl import threadpool_info

    threads = max((i["num_threads"] for i in threadpool_info()), default=1)
    return (os.getpid(), signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM),
            threads)


def _sleep(path: str) -> None:
    with open(path, "a") as fh:
        print(os.getpid(), file=fh, flush=True)
    time.sleep(600.0)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("where", [E.INPROCESS, E.PROCESSES])
def test_results_come_back_in_order_and_a_task_error_stays_in_its_future(where):
    with E.Engine(where, workers=2) as eng:
        assert eng.gather([eng.submit(_square, i) for i in range(7)]) == [i * i for i in
                                                                         range(7)]
        bad = eng.submit(_fail, 3)
        eng.wait([bad])
        with pytest.raises(ValueError, match="bad 3"):
            bad.result()


def test_execute_hands_each_result_to_on_result_and_errors_to_on_error():
    got, errors = {}, []

    def on_result(task, res):
        got[task[0]] = res
        return 1

    def on_error(task, exc):
        errors.append((task, str(exc)))
        return 1

    where = E.execute(_square, [(i,) for i in range(5)], on_result, scheduler=E.PROCESSES,
                      workers=2, window=2)
    assert got == {i: i * i for i in range(5)} and "forked" in where
    E.execute(_fail, [(1,)], on_result, scheduler=E.INPROCESS, on_error=on_error)
    assert errors == [((1,), "bad 1")]


def test_a_forked_worker_ignores_sigint_dies_on_sigterm_and_runs_blas_on_one_thread():
    with E.Engine(E.PROCESSES, workers=1) as eng:
        pid, on_int, on_term, threads = eng.submit(_pid_and_signals, 0).result()
    assert pid != os.getpid()
    assert on_int == signal.SIG_IGN and on_term == signal.SIG_DFL and threads == 1


def test_an_exception_in_the_block_kills_and_reaps_the_workers_at_once(tmp_path):
    pids = tmp_path / "pids"
    with pytest.raises(KeyboardInterrupt):
        with E.Engine(E.PROCESSES, workers=2) as eng:
            eng.submit(_sleep, str(pids))
            eng.submit(_sleep, str(pids))
            while len(pids.read_text().split() if pids.exists() else []) < 2:
                time.sleep(0.02)  # both workers busy for 10 minutes
            t0 = time.monotonic()
            raise KeyboardInterrupt
    assert time.monotonic() - t0 < 2.0
    busy = [int(x) for x in pids.read_text().split()]
    assert all(_gone(pid) for pid in busy)  # killed and reaped: not even a zombie


def test_placement_runs_small_work_here_and_keeps_a_named_scheduler():
    assert E.placement(None, E.IN_PROCESS_SECONDS / 2, 2) == E.INPROCESS
    assert E.placement(None, E.IN_PROCESS_SECONDS * 2, 1) == E.INPROCESS
    assert E.placement(None, E.IN_PROCESS_SECONDS * 2, 2) == E.LOCAL
    assert E.placement("tcp://h:1", 0.0, 2) == "tcp://h:1"


def test_default_workers_is_one_per_usable_core_and_at_most_one_per_task():
    cores = len(os.sched_getaffinity(0))
    assert E.default_workers() == cores
    assert E.default_workers(1) == 1


@pytest.mark.parametrize("bad", ["nonsense", "http://h:1", "tcp://host"])
def test_a_bad_scheduler_is_one_line_naming_what_is_accepted(bad):
    with pytest.raises(ConfigError, match="expected tcp://HOST:PORT, local or inprocess"):
        E.check_scheduler(bad)


def test_an_interrupt_during_the_normal_close_kills_the_workers_and_goes_on(tmp_path):
    """Ctrl-C while the engine waits for its workers to end (the shutdown phase: the block
    is done, a task still running) is an interrupt like one during the work: the workers
    are killed at once and the KeyboardInterrupt propagates (it was lost in the wait)."""
    import threading

    pids = tmp_path / "pids"
    busy: list[int] = []
    timer = None
    # the Ctrl-C this test sends must raise here even where the suite inherited SIGINT
    # ignored (``cmd &``, nohup): Python's own handler for the test's length
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with E.Engine(E.PROCESSES, workers=1) as eng:
                eng.submit(_sleep, str(pids))
                while not (pids.exists() and pids.read_text().split()):
                    time.sleep(0.02)
                busy = [int(x) for x in pids.read_text().split()]
                timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
                timer.start()
                t0 = time.monotonic()
            # the block ends normally: the close waits for the 10-minute task
        assert time.monotonic() - t0 < 2.0
        assert all(_gone(pid) for pid in busy)
    finally:
        signal.signal(signal.SIGINT, old_int)
        if timer is not None:
            timer.cancel()
        for pid in busy:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
