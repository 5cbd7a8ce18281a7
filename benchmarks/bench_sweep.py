"""Sweep engine: throughput on 1 and 2 workers, overhead against in-process ``simulate``,
and the memory of a large sweep against a small one.  Run by hand, not by CI::

    PYTHONPATH=. python benchmarks/bench_sweep.py            # about 6 minutes
    PYTHONPATH=. python benchmarks/bench_sweep.py --quick    # smaller memory sweep

The work: 1000 runs of FL3 + pinv, 100 s each (10 000 steps), every run a different random
initial position offset.  Measured side by side in one run:

* in-process baseline: the same 1000 runs as a plain loop of
  ``simulate(base, "pinv", duration=100, overrides=run's values)`` (and of that plus
  ``compute_metrics``, which is what a row needs);
* the engine on a LocalCluster of 1 and of 2 single-threaded workers, started and warmed
  before the clock starts (its start-up is reported on its own), and end to end with the
  embedded cluster ``tiltalloc sweep`` starts itself;
* peak memory (driver and largest worker, ru_maxrss) of a 100 000-run sweep of 1 s runs
  against a 1 000-run one, each in a fresh process.

The machine may be shared: the load average is printed beside each measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

N_RUNS = 1000
DURATION = 100.0

SPEC = {"scenario": "fl3", "allocators": ["pinv"], "duration": DURATION, "seed": 3,
        "samples": N_RUNS,
        "random": {"initial.position": {"uniform": [-0.5, 0.5], "offset": True}}}


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load {a:.2f} {b:.2f} {c:.2f}"


def baseline(spec) -> tuple[float, float, int, float, float]:
    """(wall s of simulate only, wall s of simulate + metrics, steps, and the CPU seconds of
    both) over the runs."""
    from tiltalloc.alloc import load_scenario, simulate
    from tiltalloc.analysis import metrics as M
    from tiltalloc.analysis.sweep import load_spec
    from tiltalloc.analysis.sweep.plan import _plan

    sp = load_spec(spec)
    plan = _plan(json.dumps(sp.to_dict()))
    base = load_scenario(spec["scenario"])
    ovs = [plan.values(p) for p in range(sp.n_points)]  # the draws are not timed
    simulate(base, "pinv", duration=DURATION)  # kernels loaded
    t0, c0 = time.perf_counter(), time.process_time()
    steps = 0
    for ov in ovs:
        steps += simulate(base, "pinv", duration=DURATION, overrides=ov).steps_done
    t_sim, c_sim = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    for ov in ovs:
        r = simulate(base, "pinv", duration=DURATION, overrides=ov)
        M.compute_metrics(r)
        M.integral_squared_error(r)
    return (t_sim, time.perf_counter() - t0, steps, c_sim, time.process_time() - c0)


def engine(spec, workers: int) -> tuple[float, float, float, float]:
    """(start-up seconds of a warmed LocalCluster, sweep seconds on it, CPU seconds of its
    workers and of this process -- client, scheduler, Parquet writes -- during the sweep)."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    from tiltalloc.analysis.sweep import LOCAL_CLUSTER_CONFIG, load_spec, sweep
    from tiltalloc.analysis.sweep.plan import warm as _warm

    t0 = time.perf_counter()
    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # as the engine's
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    client.run(_warm, json.dumps(load_spec(spec).to_dict()))  # kernels loaded in each worker
    t_start = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory() as d:
            w0 = client.run(time.process_time)
            t0, c0 = time.perf_counter(), time.process_time()
            res = sweep(spec, Path(d) / "rows", scheduler=cluster.scheduler_address)
            t_run, c_drv = time.perf_counter() - t0, time.process_time() - c0
            w1 = client.run(time.process_time)
            assert res.complete, res.summary()
    finally:
        client.close()
        cluster.close()
    return t_start, t_run, sum(w1[k] - w0[k] for k in w0), c_drv


def end_to_end(spec, workers: int) -> float:
    from tiltalloc.analysis.sweep import sweep

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = sweep(spec, Path(d) / "rows", scheduler="local", workers=workers)
        assert res.complete
        return time.perf_counter() - t0


MEM_CHILD = r"""
import json, resource, sys, tempfile, time
from pathlib import Path
from tiltalloc.analysis.sweep import sweep
spec = json.loads(sys.argv[1])
with tempfile.TemporaryDirectory() as d:
    t0 = time.perf_counter()
    res = sweep(spec, Path(d) / "rows", scheduler="local", workers=2)
    wall = time.perf_counter() - t0
    n = res.n_written
print(json.dumps({"driver_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "worker_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
                  "rows": n, "wall": wall, "batch": res.batch_size}))
"""


def memory(n_runs: int) -> dict:
    spec = {"scenario": "fl3", "allocators": ["pinv"], "duration": 1.0, "seed": 5,
            "samples": n_runs,
            "random": {"initial.position": {"uniform": [-0.5, 0.5], "offset": True}}}
    r = subprocess.run([sys.executable, "-c", MEM_CHILD, json.dumps(spec)],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="memory sweep of 20 000, not 100 000")
    ap.add_argument("--no-memory", action="store_true", help="skip the memory sweeps")
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleaved rounds of the throughput measurements (default 3)")
    args = ap.parse_args()

    print(f"work: {N_RUNS} runs of FL3 + pinv, {DURATION:g} s each; {os.cpu_count()} cores; "
          f"{load()}; best of {args.rounds} interleaved rounds (the machine is shared: the "
          "minimum is the least disturbed measurement of each)")
    best: dict[str, tuple] = {}

    def keep(name: str, value: tuple) -> None:
        if name not in best or value[0] < best[name][0]:
            best[name] = value

    for r in range(args.rounds):
        t_sim, t_row, steps, c_sim, c_row = baseline(SPEC)
        keep("sim", (t_sim, c_sim))
        keep("row", (t_row, c_row))
        for w in (1, 2):
            t_start, t_run, c_wrk, c_drv = engine(SPEC, w)
            keep(f"engine{w}", (t_run, c_wrk, c_drv, t_start))
        print(f"  round {r + 1}: in-process {t_sim:.2f} / {t_row:.2f} s, engine "
              f"{best['engine1'][0]:.2f} / {best['engine2'][0]:.2f} s so far ({load()})")
    (t_sim, c_sim), (t_row, c_row) = best["sim"], best["row"]
    per_sim, per_row = t_sim / N_RUNS, t_row / N_RUNS
    print(f"in-process simulate loop:            {t_sim:6.2f} s  {N_RUNS / t_sim:7.1f} runs/s  "
          f"{steps / t_sim / 1e6:5.2f} M steps/s   CPU {c_sim:6.2f} s")
    print(f"in-process simulate + metrics loop:  {t_row:6.2f} s  {N_RUNS / t_row:7.1f} runs/s  "
          f"{steps / t_row / 1e6:5.2f} M steps/s   CPU {c_row:6.2f} s")
    rates = {}
    for w in (1, 2):
        t_run, c_wrk, c_drv, t_start = best[f"engine{w}"]
        rates[w] = N_RUNS / t_run
        print(f"engine, {w} worker{'s' if w > 1 else ' '} (warm cluster):     {t_run:6.2f} s  "
              f"{rates[w]:7.1f} runs/s  {steps / t_run / 1e6:5.2f} M steps/s   CPU workers "
              f"{c_wrk:6.2f} s + driver {c_drv:5.2f} s; cluster start-up {t_start:.1f} s")
    t_run, c_wrk, c_drv, _ = best["engine1"]
    over_sim = (t_run / N_RUNS - per_sim) / per_sim
    over_row = (t_run / N_RUNS - per_row) / per_row
    cpu_sim = (c_wrk + c_drv - c_sim) / c_sim
    cpu_row = (c_wrk + c_drv - c_row) / c_row
    eff = rates[2] / (2 * rates[1])
    print(f"parallel efficiency on 2 workers:    {eff:.3f}  (runs/s on 2 / (2 x runs/s on 1))")
    print(f"overhead per run, 1 worker against in-process simulate:            "
          f"{100 * over_sim:+.1f} %  ({1e3 * (t_run / N_RUNS - per_sim):+.2f} ms of "
          f"{1e3 * per_sim:.2f} ms)")
    print(f"overhead per run, 1 worker against in-process simulate + metrics:  "
          f"{100 * over_row:+.1f} %  ({1e3 * (t_run / N_RUNS - per_row):+.2f} ms of "
          f"{1e3 * per_row:.2f} ms; a row needs both)")
    print(f"CPU overhead per run (workers + driver), 1 worker, against simulate: "
          f"{100 * cpu_sim:+.1f} %; against simulate + metrics: {100 * cpu_row:+.1f} %")
    print("  (CPU time is less distorted than wall time by other load, not free of it: the "
          "Dask threads beside the task -- heartbeats, monitors -- cost CPU per second of wall "
          "time, so a loaded machine inflates their share)")
    for w in (1, 2):
        t = end_to_end(SPEC, w)
        print(f"end to end, embedded LocalCluster of {w}: {t:6.2f} s  {N_RUNS / t:7.1f} runs/s "
              f"(start-up included; {load()})")

    if args.no_memory:
        return
    big = 20_000 if args.quick else 100_000
    small, large = memory(1000), memory(big)
    print(f"memory, sweep of 1 s runs on 2 workers   ({load()}):")
    for n, m in ((1000, small), (big, large)):
        print(f"  {n:>7} runs: driver peak {m['driver_kb'] / 1024:7.1f} MiB, largest worker "
              f"{m['worker_kb'] / 1024:7.1f} MiB, {m['wall']:6.1f} s, batches of {m['batch']}")
    print(f"  ratio {big} / 1000: driver {large['driver_kb'] / small['driver_kb']:.3f}, "
          f"worker {large['worker_kb'] / small['worker_kb']:.3f}")


if __name__ == "__main__":
    main()
