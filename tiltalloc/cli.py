"""The ``tiltalloc`` command line (design section 9).

Bad input exits with status 2 and one line saying what is wrong and what is accepted; a run
that stops on a numerical failure exits with status 1 after writing what it has.  This is
the top layer: ``compare``, ``sweep`` and ``analyze`` come from :mod:`tiltalloc.analysis`,
``report`` from :mod:`tiltalloc.reports`, each imported only when its command runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .alloc.errors import ConfigError, TiltallocError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2
        self.exit(2, f"tiltalloc: error: {message}\n")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tiltalloc", description="Control allocation in feedback-linearisation "
                "loops of the tilt vehicle (Shen & Tsuchiya).")
    from . import __version__

    p.add_argument("--version", action="version", version=f"tiltalloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("scenarios", help="list the built-in scenarios, allocators and --set keys")

    def common(sp, allocator=True):
        sp.add_argument("scenario", help="fl3, gait, fl4 or a path to a scenario .toml")
        if allocator:
            sp.add_argument("--allocator", help="allocation method (see `tiltalloc scenarios`)")
        sp.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. vehicle.mass=1.0 (repeatable)")

    s = sub.add_parser("simulate", help="run one scenario with one allocator")
    common(s)
    s.add_argument("--duration", type=_positive_float, help="simulated time [s]")
    s.add_argument("--dt", type=_positive_float, help="ode3 step [s]")
    s.add_argument("--every", type=_positive_int, help="record every N-th step")
    s.add_argument("--csv", metavar="FILE", help="write the time series as CSV")
    s.add_argument("--json", metavar="FILE", help="write summary, parameters and series as JSON")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")

    c = sub.add_parser("compare", help="run one scenario with several allocators")
    common(c, allocator=False)
    c.add_argument("--allocators", required=True, help="comma list, e.g. pinv,nullspace,qp")
    c.add_argument("--duration", type=_positive_float, help="simulated time [s]")
    c.add_argument("--json", metavar="FILE", help="write the table as JSON")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    a = sub.add_parser("analyze", help="linear, saturation and drift analysis of a scenario")
    common(a)
    a.add_argument("--json", metavar="FILE", help="write the analysis as JSON")

    w = sub.add_parser("sweep", help="a grid / Monte Carlo sweep on Dask, rows to Parquet")
    w.add_argument("spec", metavar="SPEC.toml", help="the sweep spec (see the README)")
    w.add_argument("--out", metavar="DIR", help="output directory (default SPEC-sweep)")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="tcp://HOST:PORT of a running Dask scheduler (default: a local "
                        "cluster, or this process for small sweeps; 'local' or "
                        "'inprocess' force one)")
    w.add_argument("--workers", type=_positive_int, help="local worker processes "
                   "(default one per core)")
    w.add_argument("--resume", action="store_true", help="run only the rows missing in --out")
    w.add_argument("--plot", metavar="FILE", help="write a figure of the sweep (PNG/PDF)")
    w.add_argument("--batch-size", type=_positive_int, metavar="N",
                   help="runs per task (default: about 0.5 s of work)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")

    r = sub.add_parser("report", help="write the PDF report on the built-in scenarios")
    r.add_argument("--out", default="tiltalloc-report.pdf", metavar="FILE", help="PDF path")
    r.add_argument("--quick", action="store_true", help="shorter runs (for CI)")
    return p


def _cmd_scenarios(args) -> int:
    from .alloc.allocators import describe_allocators
    from .alloc.scenario import SCENARIO_KEYS, builtin_scenarios, load_scenario

    print("scenarios:")
    for name in builtin_scenarios():
        sc = load_scenario(name)
        print(f"  {name:9s} {sc.data['description']}  (allocator {sc.allocator_name}, "
              f"{sc.get('sim.duration'):g} s, dt {sc.get('sim.dt'):g} s)")
    print("allocators:")
    for name, text in describe_allocators().items():
        print(f"  {name:14s} {text}")
    print("--set keys:")
    for key, f in SCENARIO_KEYS.items():
        print(f"  {key:27s} {f.explain()}")
    from .alloc.references import REFERENCE_KINDS

    for kind, cls in REFERENCE_KINDS.items():
        print(f"reference keys of kind {kind}:")
        for k, (_, _, text) in cls.keys.items():
            print(f"  {'reference.' + k:27s} {text}")
    return 0


def _cmd_simulate(args) -> int:
    from .alloc.io import check_output_path
    from .alloc.scenario import load_scenario
    from .alloc.simulator import simulate

    sc = load_scenario(args.scenario, args.sets)
    for path in (args.csv, args.json):
        if path:
            check_output_path(path)
    res = simulate(sc, args.allocator, duration=args.duration, dt=args.dt, every=args.every,
                   progress=not args.no_progress)
    s = res.summary()
    lim = ("never" if s["first_limit_time"] is None
           else f"{s['time_at_limit']:.4g} s (first at t = {s['first_limit_time']:.4g} s)")
    print(f"{s['scenario']} + {s['allocator']}: {s['status']}, t_end = {s['t_end']:.6g} s, "
          f"{s['steps']} steps at {s['steps_per_second'] / 1e6:.2f} M steps/s"
          f"{'' if s['compiled'] else ' (Python allocator loop)'}")
    print(f"  final error     {s['final_error']:.3e} m   (max {s['max_error']:.3g} m)")
    print(f"  omega^2 final   {s['final_q1']:.6g}, {s['final_q2']:.6g}   "
          f"|q1-q2|/(q1+q2) = {s['final_split_ratio']:.4f}")
    print(f"  split angle     {s['final_split_angle']:+.4f} rad   min omega {s['min_omega']:.4g}")
    print(f"  at a limit      {lim}")
    print(f"  allocations     {s['allocations']} ({s['fallbacks']} fallbacks, "
          f"{s['at_bound']} at a bound)")
    if s["fault_time"] is not None:
        if s["fault_recovered"]:
            print(f"  fault           at t = {s['fault_time']:.4g} s, recovered after "
                  f"{s['recovery_time']:.4g} s (peak error {s['fault_peak_error']:.3g} m, "
                  f"then RMS {s['recovered_error']:.3g} m)")
        else:
            print(f"  fault           at t = {s['fault_time']:.4g} s, NOT recovered "
                  f"(peak error {s['fault_peak_error']:.3g} m, final {s['final_error']:.3g} m)")
    if args.csv:
        res.to_csv(args.csv)
        print(f"  wrote {args.csv} ({len(res.data)} rows)")
    if args.json:
        res.to_json(args.json)
        print(f"  wrote {args.json}")
    if not res.ok:
        print(f"tiltalloc: {res.message}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "scenarios":
            return _cmd_scenarios(args)
        if args.command == "simulate":
            return _cmd_simulate(args)
        if args.command == "compare":
            from .analysis.compare import run_cli
            return int(run_cli(args) or 0)
        if args.command == "sweep":
            from .analysis.sweep import run_cli
            return int(run_cli(args) or 0)
        if args.command == "analyze":
            from .analysis.cli import run_cli
            return int(run_cli(args) or 0)
        if args.command == "report":
            from .reports.cli import run_cli
            return int(run_cli(args) or 0)
    except ConfigError as exc:
        print(f"tiltalloc: error: {exc}", file=sys.stderr)
        return 2
    except TiltallocError as exc:
        print(f"tiltalloc: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tiltalloc: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

