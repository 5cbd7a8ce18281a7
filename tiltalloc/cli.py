"""The ``tiltalloc`` command line (design section 9).

Bad input exits with status 2 and one line saying what is wrong and what is accepted; a run
that stops on a numerical failure exits with status 1 after writing what it has.  SIGINT and
SIGTERM end any command alike: the engine ends the worker processes it started
(:mod:`tiltalloc.alloc.engine`), every output is either complete or absent, and the exit
status is 130 or 143 with the one line ``tiltalloc: interrupted``.
A closed standard output (``| head``) ends the command quietly.  This is the top layer:
``compare``, ``sweep`` and ``analyze`` come from :mod:`tiltalloc.analysis`, ``report`` from
:mod:`tiltalloc.reports`, each imported only when its command runs.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import os
import select
import signal
import sys
import tempfile
from collections.abc import Sequence

from ._version import __version__
from .alloc.errors import ConfigError, TiltallocError, shorten
from .alloc.scenarios import names as _builtins  # the registry: file names only, cheap
from .alloc.status import Status

__all__ = ["main", "run", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2
        self.exit(2, f"tiltalloc: error: {message}\n")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shorten(text)} is not a number") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shorten(text)} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{shorten(text)} must be an integer >= 1")
    return v


def _path(text: str) -> str:
    """A file or directory argument: never empty (``''`` was silently no output at all)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is empty: give a path")
    return text


def _every(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{shorten(text)} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{shorten(text)} must be an integer >= 0 "
                                         "(0: automatic)")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tiltalloc", description="Control allocation in feedback-linearisation "
                "loops of the tilt vehicle (Shen & Tsuchiya).")
    p.add_argument("--version", action="version", version=f"tiltalloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sc = sub.add_parser("scenarios", help="list the built-in scenarios, allocators and --set "
                        "keys")
    sc.add_argument("--show", metavar="NAME", type=_path,
                    help="print a scenario (built-in or file), fully resolved, as TOML that "
                    "loads back unchanged")

    scenario_help = ("a built-in (" + ", ".join(_builtins()) + ") or a path to a scenario "
                     ".toml")

    def common(sp, allocator=True):
        sp.add_argument("scenario", type=_path, help=scenario_help)
        if allocator:
            sp.add_argument("--allocator", help="allocation method (see `tiltalloc scenarios`)")
        sp.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. vehicle.mass=1.0 (repeatable)")

    s = sub.add_parser("simulate", help="run one scenario with one allocator")
    common(s)
    s.add_argument("--duration", type=_positive_float, help="simulated time [s]")
    s.add_argument("--dt", type=_positive_float, help="ode3 step [s]")
    s.add_argument("--every", type=_every, help="record every N-th step (0: automatic)")
    s.add_argument("--csv", metavar="FILE", type=_path,
                   help="write the time series as CSV (- for stdout)")
    s.add_argument("--json", metavar="FILE", type=_path,
                   help="write summary, parameters and series as JSON (- for stdout)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--quiet", action="store_true", help="print only errors")

    c = sub.add_parser("compare", help="run one scenario with several allocators")
    common(c, allocator=False)
    c.add_argument("--allocators", required=True, help="comma list, e.g. pinv,nullspace,qp")
    c.add_argument("--duration", type=_positive_float, help="simulated time [s]")
    c.add_argument("--json", metavar="FILE", type=_path, help="write the table as JSON")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.add_argument("--quiet", action="store_true", help="print only errors")

    a = sub.add_parser("analyze", help="linear, saturation and drift analysis of a scenario")
    common(a)
    a.add_argument("--json", metavar="FILE", type=_path, help="write the analysis as JSON")
    a.add_argument("--quiet", action="store_true", help="print only errors")
    a.add_argument("--no-gain-scan", action="store_true",
                   help="skip the whole-input gain margins (u -> g u per actuator, the orbit "
                        "shot again at each g: most of the analysis's time)")
    a.add_argument("--map", metavar="A,B",
                   help="the invertibility map's two state coordinates, each optionally "
                        "NAME=LO:HI (default per loop, e.g. omega1,omega2)")
    a.add_argument("--map-at", metavar="NAME=V,...",
                   help="other coordinates pinned for the whole map, e.g. omega1=0,omega3=0")
    a.add_argument("--map-points", type=int, metavar="N",
                   help="grid points per axis of the map (3..401, default 61)")

    ad = sub.add_parser("advise", help="which allocator to use: every applicable one run "
                        "from a few starts and analysed on its orbit, ranked")
    common(ad, allocator=False)
    ad.add_argument("--allocators", help="comma list (default: every applicable one)")
    ad.add_argument("--starts", type=_positive_int, default=8, help="starts per allocator: "
                    "the scenario's own and N-1 with the position moved 1 m (default 8)")
    ad.add_argument("--duration", type=_positive_float, default=20.0,
                    help="simulated time of each run [s] (default 20)")
    ad.add_argument("--no-stability", action="store_true", help="skip the orbit analyses")
    ad.add_argument("--stability-budget", type=_positive_float, default=200.0, metavar="S",
                    help="CPU seconds each orbit analysis may take (default 200)")
    ad.add_argument("--json", metavar="FILE", type=_path, help="write the answer as JSON "
                    "(- for stdout)")
    ad.add_argument("--no-progress", action="store_true", help="no progress bar")
    ad.add_argument("--quiet", action="store_true", help="print only errors")

    w = sub.add_parser("sweep", help="a grid / Monte Carlo sweep on Dask, rows to Parquet")
    w.add_argument("spec", metavar="SPEC.toml", type=_path,
                   help="the sweep spec (see docs/sweeps.md)")
    w.add_argument("--out", metavar="DIR", type=_path, help="output directory (default SPEC-sweep)")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="tcp://HOST:PORT of a running Dask scheduler (default: a local "
                        "cluster, or this process for small sweeps; 'local' or "
                        "'inprocess' force one)")
    w.add_argument("--workers", type=_positive_int, help="local worker processes "
                   "(default one per core)")
    w.add_argument("--resume", action="store_true", help="run only the rows missing in --out")
    w.add_argument("--plot", metavar="FILE", type=_path,
                   help="write a figure of the sweep (PNG/PDF/SVG)")
    w.add_argument("--batch-size", type=_positive_int, metavar="N",
                   help="runs per task (default: about 0.5 s of work)")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")

    al = sub.add_parser("allocate", help="solve the allocation problems in a .json/.toml/.npz "
                        "file (any m x n), outside any loop")
    al.add_argument("file", metavar="FILE", type=_path,
                    help="keys B, nu (one problem, or N stacked), optional lo, hi, weights, "
                    "output_weights, epsilon, u_pref, u0, pin, pin_values")
    al.add_argument("--method", metavar="NAME", help="qp (default), gait, rpi, pinv, wpinv, "
                    "nullspace or a qp-<backend>")
    al.add_argument("--out", metavar="FILE", type=_path,
                    help="write the results as JSON (- for stdout, the default)")

    r = sub.add_parser("report", help="write the PDF report on the built-in scenarios")
    r.add_argument("--out", default="tiltalloc-report.pdf", metavar="FILE", type=_path,
                   help="PDF path")
    r.add_argument("--quick", action="store_true", help="shorter runs (for CI)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--quiet", action="store_true", help="print only errors")
    return p


def _cmd_scenarios(args) -> int:
    # deferred (numba, numpy): each command loads only what it runs, so --help stays quick
    from .alloc.allocators import describe_allocators
    from .alloc.loops import LOOPS
    from .alloc.references import REFERENCE_KINDS
    from .alloc.scenario import (
        SCENARIO_KEYS,
        builtin_scenarios,
        load_scenario,
        loop_keys,
        resolve_scenario,
        to_toml,
    )

    if args.show is not None:
        # what simulate would refuse (an allocator unknown or not for this loop) is refused
        sc = resolve_scenario(args.show)
        # a comment line holds no line break: a name "a\nb" stays one line (escaped)
        esc = json.dumps(f"{sc.name}, fully resolved (tiltalloc scenarios --show "
                         f"{args.show})", ensure_ascii=False)[1:-1]
        print(f"# {esc}")
        print(to_toml(sc.data), end="")
        return 0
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
    for kind, cls in REFERENCE_KINDS.items():
        print(f"reference keys of kind {kind}:")
        for k, (_, _, text) in cls.keys.items():
            print(f"  {'reference.' + k:27s} {text}")
    for spec in LOOPS.values():
        if spec.keys:  # a loop family with keys of its own (the 3-D loop)
            print(f"--set keys of the {spec.name} loop ({spec.description}); rotors as "
                  "[[vehicle.rotor]] tables (position, axis, spin, tilt_axis, k_f, k_m):")
            for key, f in loop_keys(spec).items():
                print(f"  {key:27s} {f.explain()}")
    return 0


def _cmd_simulate(args) -> int:
    # deferred (numba, numpy), as above
    from .alloc.io import STDOUT, check_output_paths
    from .alloc.scenario import load_scenario
    from .alloc.simulator import simulate

    sc = load_scenario(args.scenario, args.sets)
    check_output_paths({"--csv": args.csv, "--json": args.json}, allow_stdout=True)
    to_stdout = STDOUT in (args.csv, args.json)
    res = simulate(sc, args.allocator, duration=args.duration, dt=args.dt, every=args.every,
                   progress=_progress(args))
    # the summary goes to stderr when stdout carries a file
    say = _say(args, sys.stderr if to_stdout else sys.stdout)
    s = res.summary()
    lim = ("never" if s["first_limit_time"] is None
           else f"{s['time_at_limit']:.4g} s (first at t = {s['first_limit_time']:.4g} s)")
    say(f"{s['scenario']} + {s['allocator']}: {s['status']}, t_end = {_f(s['t_end'], '.6g')} s, "
        f"{s['steps']} steps{_speed(s['steps_per_second'], s['steps'])}"
        f"{'' if s['compiled'] else ' (Python allocator loop)'}")
    if hasattr(res, "summary_lines"):  # a result that says its own lines (the 3-D loop's)
        for line in res.summary_lines():
            say(line)
    else:
        _say_planar(say, s, lim)
    failed = []
    # each output on its own: a CSV that cannot be written does not cost the JSON
    for path, write, what in ((args.csv, res.to_csv, f"({len(res.data)} rows)"),
                              (args.json, res.to_json, "")):
        if not path:
            continue
        try:
            write(path)
        except BrokenPipeError:
            raise  # a reader that closed the pipe: the command ends quietly (main)
        except (TiltallocError, OSError) as exc:
            failed.append(str(exc) if isinstance(exc, TiltallocError)
                          else f"cannot write {path}: {exc.strerror or exc}")
            continue
        if path != STDOUT:
            say(f"  wrote {path} {what}".rstrip())
    for msg in failed:
        print(f"tiltalloc: {msg}", file=sys.stderr)
    if res.status == Status.INTERRUPTED:
        raise KeyboardInterrupt  # outputs are written (complete, up to the interrupt)
    if not res.ok:
        print(f"tiltalloc: {res.message}", file=sys.stderr)
        return 1
    if res.message:  # e.g. a user allocator's bad results, taken as fallbacks
        print(f"tiltalloc: warning: {res.message}", file=sys.stderr)
    return 1 if failed else 0


def _say_planar(say, s, lim) -> None:
    """The summary lines of a planar run."""
    say(f"  final error     {_f(s['final_error'], '.3e')} m   (max {_f(s['max_error'], '.3g')} m)")
    say(f"  omega^2 final   {_f(s['final_q1'], '.6g')}, {_f(s['final_q2'], '.6g')}   "
        f"|q1-q2|/(q1+q2) = {_f(s['final_split_ratio'], '.4f')}")
    say(f"  split angle     {_f(s['final_split_angle'], '+.4f')} rad   min omega "
        f"{_f(s['min_omega'], '.4g')}")
    say(f"  at a limit      {lim}")
    say(f"  allocations     {s['allocations']} ({s['fallbacks']} fallbacks, "
        f"{s['at_bound']} at a bound)")
    if s.get("fault_time") is not None:
        if s["fault_recovered"]:
            say(f"  fault           at t = {s['fault_time']:.4g} s, recovered after "
                f"{_f(s['recovery_time'], '.4g')} s (peak error "
                f"{_f(s['fault_peak_error'], '.3g')} m, then RMS "
                f"{_f(s['recovered_error'], '.3g')} m)")
        else:
            say(f"  fault           at t = {s['fault_time']:.4g} s, NOT recovered "
                f"(peak error {_f(s['fault_peak_error'], '.3g')} m, final "
                f"{_f(s['final_error'], '.3g')} m)")


def _cmd_allocate(args) -> int:
    # deferred: the solver loads numba and numpy, which --help and the other commands skip
    from .alloc.allocators.problem_file import solve_file
    from .alloc.io import STDOUT, check_output_path, write_text

    out = args.out or STDOUT
    check_output_path(out, allow_stdout=True)
    res = solve_file(args.file, args.method)
    write_text(out, json.dumps(res, indent=1) + "\n")
    statuses = res["status"] if isinstance(res["status"], list) else [res["status"]]
    failed = [s for s in statuses if s not in ("ok", "at_bound")]
    if out != STDOUT:
        print(f"wrote {out} ({res['problems']} problems, {len(failed)} not solved)")
    if failed:
        print(f"tiltalloc: {len(failed)} of {len(statuses)} problems not solved "
              f"({', '.join(sorted(set(failed)))})", file=sys.stderr)
        return 1
    return 0


def _f(x, fmt: str) -> str:
    """A summary number, ``-`` where it does not exist (never ``nan``)."""
    return "-" if x is None else format(x, fmt)


def _speed(sps, steps) -> str:
    if sps is None or not steps:
        return ""
    # always in M steps/s: a unit that flipped to k under load made the same run read
    # differently (and failed the README's examples)
    return f" at {sps / 1e6:.3g} M steps/s"


def _progress(args) -> bool:
    """Progress bars only on a terminal, and not with --no-progress or --quiet."""
    return (not getattr(args, "no_progress", False) and not getattr(args, "quiet", False)
            and sys.stderr.isatty())


def _say(args, stream=None):
    if getattr(args, "quiet", False):
        return lambda *a, **k: None
    return lambda text="": print(text, file=stream or sys.stdout)


# -- signals ----------------------------------------------------------------------------

class _Signals:
    """SIGTERM behaves as SIGINT (a KeyboardInterrupt in the main thread), and the signal
    received is remembered, so that an interrupt a library swallowed, or that surfaced as
    another exception, still ends the command as interrupted."""

    def __init__(self):
        self.received: int | None = None
        self._old: dict[int, object] = {}

    def _handler(self, signum, frame):
        if self.received is None:
            self.received = signum
        raise KeyboardInterrupt

    def _unraisable(self, info):
        # An interrupt that lands in a finaliser or weakref callback cannot propagate;
        # Python would print "Exception ignored ... KeyboardInterrupt". The signal is
        # remembered already, so the command still ends as interrupted: say nothing.
        if self.received is not None and isinstance(info.exc_value, KeyboardInterrupt):
            return
        self._old_hook(info)

    def __enter__(self):
        self._old_hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError, OSError):  # not the main thread
                old = signal.getsignal(sig)
                if sig == signal.SIGINT and old is signal.SIG_IGN:
                    continue  # started in the background with SIGINT ignored: keep it so
                self._old[sig] = old
                signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        sys.unraisablehook = self._old_hook
        for sig, old in self._old.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, old)
        return False


def run() -> None:
    """The process entry point (``tiltalloc``, ``python -m tiltalloc``): :func:`main`, then
    exit.  After an interrupt the exit skips the interpreter's teardown: with numba, SciPy
    and Dask loaded, finalising their modules took about 1 s (measured), the larger part of
    the 2 s an interrupted command has to end in.  Nothing is lost: by then the engine has
    ended its workers, every output is complete or removed, and the atexit handlers and
    the buffered output are run and flushed first.

    A signal that comes after :func:`main` has put its own handlers back (the output is
    written; the process is on its way out) still ends the command as every interrupt does:
    the output flushed, the line ``tiltalloc: interrupted``, status 130 or 143 -- not a
    silent death by SIGTERM's default action."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, OSError):
            if not (sig == signal.SIGINT and signal.getsignal(sig) is signal.SIG_IGN):
                signal.signal(sig, _late_signal)
    rc = main()
    if rc in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        with contextlib.suppress(BaseException):
            atexit._run_exitfuncs()
        _stop_resource_tracker()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(BaseException):
                stream.flush()
        os._exit(rc)
    sys.exit(rc)


def _late_signal(signum, frame) -> None:
    """SIGINT/SIGTERM outside :func:`main`'s handlers (see :func:`run`)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(BaseException):
            stream.flush()
    with contextlib.suppress(BaseException):
        os.write(2, b"tiltalloc: interrupted\n")
    os._exit(128 + int(signum))


def _stop_resource_tracker() -> None:
    """End and reap multiprocessing's resource tracker (started by the spawned Dask workers)
    before exiting: left to notice the exit itself, it ends after this process and stays a
    zombie of its adoptive parent for a while (1-2 s under load, measured)."""
    rt = sys.modules.get("multiprocessing.resource_tracker")
    tracker = getattr(rt, "_resource_tracker", None)
    if tracker is not None and getattr(tracker, "_fd", None) is not None:
        with contextlib.suppress(Exception):
            tracker._stop()  # private, but the only way to close and reap it


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so that the final flush is silent."""
    with contextlib.suppress(Exception):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _stdout_closed() -> bool:
    """Whether standard output is a pipe whose reader has gone (POLLERR on Linux)."""
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):
        return True  # no usable standard output at all


def _tolerant_streams() -> None:
    """Text a terminal's encoding cannot show (the omega of a table header under
    ``PYTHONIOENCODING=ascii``) is escaped, not a UnicodeEncodeError."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            if stream is not None and stream.errors == "strict":
                stream.reconfigure(errors="backslashreplace")


def _quiet_setup() -> None:
    """Set-up messages of the libraries do not come before a one-line error: the numba cache
    warning waits for the end of the command (``tiltalloc.alloc._jit``), and matplotlib,
    whose config directory cannot be written (a read-only home), gets a private one instead
    of logging two lines about the temporary directory it would make."""
    os.environ.setdefault("TILTALLOC_DEFER_WARNINGS", "1")
    if "MPLCONFIGDIR" not in os.environ:
        home = os.path.expanduser("~")
        conf = os.environ.get("XDG_CONFIG_HOME") or os.path.join(home, ".config")
        target = os.path.join(conf, "matplotlib")
        probe = target if os.path.isdir(target) else conf
        if not (os.path.isdir(probe) and os.access(probe, os.W_OK)):
            with contextlib.suppress(OSError):
                os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="tiltalloc-mpl-")


def _flush_warnings(rc: int) -> None:
    """Print the held-back warnings, unless the command ended on bad input (one line)."""
    jit = sys.modules.get("tiltalloc.alloc._jit")
    lines = jit.pending_warnings() if jit is not None else []
    if rc != 2:
        for line in lines:
            with contextlib.suppress(Exception):
                print(line, file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    _tolerant_streams()
    ours = "TILTALLOC_DEFER_WARNINGS" not in os.environ
    _quiet_setup()
    rc = 1
    try:
        rc = _main(argv)
    finally:
        _flush_warnings(rc)
        if ours:  # an API caller in this process (a test, a notebook) sees warnings at once
            os.environ.pop("TILTALLOC_DEFER_WARNINGS", None)
    return rc


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    with _Signals() as sigs:
        try:
            rc = _dispatch(args)
        except KeyboardInterrupt:
            rc = -1
        except BrokenPipeError as exc:
            if not _stdout_closed():  # another pipe (a worker's, a subprocess's): an error
                print(f"tiltalloc: {exc.strerror or exc}", file=sys.stderr)
                return 1
            # the reader took what it wanted (``| head``): a quiet, successful end
            _quiet_stdout()
            return 0
        except ConfigError as exc:
            if sigs.received is None:
                print(f"tiltalloc: error: {exc}", file=sys.stderr)
                return 2
            rc = -1
        except Exception:
            if sigs.received is None:
                raise
            rc = -1  # the interrupt surfaced as another error (e.g. zlib.error in a writer)
        if rc == -1 or sigs.received is not None:
            # interrupted, or an interrupt a library swallowed: exit as interrupted.  The
            # engine has ended its workers on the way out (tiltalloc.alloc.engine), and
            # outputs are complete or absent (the writers are atomic)
            sig = sigs.received or signal.SIGINT
            with contextlib.suppress(Exception):
                print("tiltalloc: interrupted", file=sys.stderr)
            return 128 + int(sig)
        return rc


def _dispatch(args) -> int:
    try:
        if args.command == "scenarios":
            return _cmd_scenarios(args)
        if args.command == "simulate":
            return _cmd_simulate(args)
        if args.command == "allocate":
            return _cmd_allocate(args)
        if args.command == "compare":
            from .analysis.compare import run_cli  # deferred: numba
            return int(run_cli(args) or 0)
        if args.command == "advise":
            from .analysis.advise import run_cli  # deferred: numba, SciPy
            return int(run_cli(args) or 0)
        if args.command == "sweep":
            from .analysis.sweep import run_cli  # deferred: numba
            return int(run_cli(args) or 0)
        if args.command == "analyze":
            from .analysis.cli import run_cli  # deferred: numba, SciPy, python-control
            return int(run_cli(args) or 0)
        if args.command == "report":
            from .reports.cli import run_cli  # deferred: numpy (tiltalloc.alloc.io)
            return int(run_cli(args) or 0)
    except ConfigError:
        raise
    except TiltallocError as exc:
        print(f"tiltalloc: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

