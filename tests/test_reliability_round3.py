"""Reliability, round three (issue 25): honest statuses, one-line errors where a traceback
was, strict inputs, and ceilings before any run.  Each test names the behaviour; its
docstring names the campaign's defect id.  (The sweep directory's ownership is in
test_sweep_owner.py.)"""

import math

import numpy as np
import pytest
from _procs import default_signals

from tiltalloc.alloc import load_scenario, simulate
from tiltalloc.alloc.errors import ConfigError


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "Traceback" not in err
    return lines[0]


# -- honest statuses ------------------------------------------------------------------------

def _routh_hurwitz_3(k1: float, k2: float, k3: float) -> bool:
    """s^3 + k1 s^2 + k2 s + k3 is Hurwitz iff all k > 0 and k1 k2 > k3 (by hand, not
    np.roots)."""
    return k1 > 0 and k2 > 0 and k3 > 0 and k1 * k2 > k3


@pytest.mark.parametrize("gains", [(-1, 3, 1), (1, 1, 5), (3, 3, 0), (1, 1, 1.1),
                                   (1, 1, 0.9), (3, 3, 1), (0.5, 4, 1.9)])
def test_gains_that_are_not_hurwitz_are_bad_input(gains):
    """Issue 25, D20 (gains whose error polynomial is not Hurwitz)."""
    text = ",".join(str(g) for g in gains)
    if _routh_hurwitz_3(*gains):
        load_scenario("fl3", [f"controller.gains={text}"])
    else:
        with pytest.raises(ConfigError, match="controller.gains"):
            load_scenario("fl3", [f"controller.gains={text}"])


@pytest.mark.parametrize("gains", ["-1,3,1", "1,1,5"])
def test_unstable_gains_exit_2_before_any_run(run_cli, gains):
    """Issue 25, D20: `simulate fl3 --set controller.gains=-1,3,1` reported ok."""
    rc, out, err = run_cli("simulate", "fl3", "--set", f"controller.gains={gains}",
                           "--allocator", "qp", "--duration", "20", "--no-progress")
    assert rc == 2 and out == ""
    assert "controller.gains" in _one_line(err) and "Hurwitz" in err


@pytest.mark.parametrize("sets", [["vehicle.mass=1e-12"], ["reference.speed=1000"],
                                  ["noise.omega=1e6"]])
def test_a_plainly_diverged_run_is_not_ok(run_cli, sets):
    """Issue 25, D20: runs whose error reached 1e8-1e13 m on the 10-m circle reported ok and
    exited 0.  The status is diverged, the verdict diverges and says so, exit 1."""
    from tiltalloc.analysis.metrics import compute_metrics, verdict

    res = simulate("fl3", "pinv", overrides=sets)
    # the bound, independently: 100 x the larger of the path's extent from its start (the
    # circle's diameter, 20 m) and the error at the start (0 here), at least 100 m
    assert np.max(res["err"]) > 100 * 20.0  # the run plainly diverged ...
    assert res.status == "diverged" and not res.ok  # ... and says so
    first = float(res["t"][np.argmax(res["err"] > 2000.0)])
    assert res.stop_time == pytest.approx(first)
    assert "diverged" in res.message and "2e+03 m" in res.message
    v, why = verdict(compute_metrics(res))
    assert v == "diverges" and "diverged" in why
    args = [a for s in sets for a in ("--set", s)]
    rc, out, err = run_cli("simulate", "fl3", *args, "--no-progress")
    assert rc == 1
    assert "fl3 + pinv: diverged" in out
    assert "diverged" in _one_line(err)


@pytest.mark.parametrize("name", ["fl3", "gait", "fl4", "ellipse", "fl3-fault", "fl3-real"])
def test_the_built_in_scenarios_do_not_count_as_diverged(name):
    """Issue 25, D20: the bound leaves every built-in scenario's transient alone."""
    res = simulate(name)
    assert res.status == "ok", res.message


def test_a_singular_stop_says_near_zero_speed_only_where_it_is():
    """Issue 25, D20: "both propellers near zero speed?" was printed where they ran at
    1e5-1e7 rad/s."""
    res = simulate("fl4", "pinv", overrides={"reference.speed": 1000.0}, duration=1.0)
    assert res.status == "singular"
    w = res.data[-1, [res.columns.index("omega1"), res.columns.index("omega2")]]
    assert np.all(np.abs(w) > 1e3)
    assert "near zero speed" not in res.message and "omega = (" in res.message
    res = simulate("fl3", "pinv", overrides={"initial.omega": [0.0, 0.0]}, duration=1.0)
    assert res.status == "singular" and "both propellers near zero speed" in res.message


@pytest.mark.parametrize("make, what", [
    (lambda u: u + 1e-3j, "complex"),
    (lambda u: u.astype(complex), "complex"),
    (lambda u: [str(x) for x in u], "dtype"),
])
def test_a_user_allocator_returning_complex_u_is_a_fallback(make, what):
    """Issue 25, D19: a complex u counted as ok, its imaginary part dropped."""
    from tiltalloc.alloc.allocators import AllocationResult, Allocator

    class Complex(Allocator):
        name = "complex-u"

        def allocate(self, p):
            return AllocationResult(make(np.linalg.pinv(p.B) @ p.nu), 0)

    res = simulate("fl3", Complex(), duration=0.05)
    s = res.summary()
    assert s["fallbacks"] == s["allocations"] > 0
    assert "complex-u" in res.message and what in res.message
    assert math.isfinite(s["final_error"])


# -- tracebacks where one line is promised --------------------------------------------------

@pytest.mark.parametrize("scenario, key", [("fl3", "reference.speed=1e308"),
                                           ("fl3", "reference.radius=1e-300"),
                                           ("ellipse", "reference.period=1e-300")])
def test_a_reference_whose_derivatives_overflow_is_one_line(run_cli, scenario, key):
    """Issue 25, D1: OverflowError."""
    rc, _, err = run_cli("simulate", scenario, "--set", key, "--no-progress")
    assert rc == 2 and "not finite up to its 4th derivative" in _one_line(err)


def test_a_deeply_nested_scenario_file_is_one_line(tmp_path, run_cli):
    """Issue 25, D4: 5000 nested [ gave RecursionError."""
    f = tmp_path / "deep.toml"
    f.write_text('base = "fl3"\n[vehicle]\nmass = ' + "[" * 5000 + "]" * 5000 + "\n")
    rc, _, err = run_cli("simulate", f, "--no-progress")
    assert rc == 2 and "nested too deeply" in _one_line(err)


def _closed_fd_1():
    import os

    os.close(1)


def test_csv_to_a_closed_stdout_is_one_line():
    """Issue 25, D15: `simulate fl3 --csv - >&-` raised TypeError."""
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "tiltalloc", "simulate", "fl3", "--duration",
                        "0.1", "--csv", "-"], preexec_fn=_closed_fd_1, stderr=subprocess.PIPE,
                       text=True, timeout=300)
    assert p.returncode == 2
    assert "standard output is closed" in _one_line(p.stderr)


def test_a_broken_pipe_ends_quietly_with_exit_0():
    """Issue 25, D14: `simulate --csv - --quiet | head -1` said "cannot write -: Broken pipe"
    and exited 1."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "tiltalloc", "simulate", "fl3", "--duration",
                          "100", "--csv", "-", "--quiet"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    assert p.stdout.readline().startswith(b"t,x,y")
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 0, err
    assert err == ""


def test_an_ascii_terminal_gets_no_unicode_error():
    """Issue 25, D22: `PYTHONIOENCODING=ascii compare` raised UnicodeEncodeError on the
    omega of the header."""
    import os
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "tiltalloc", "compare", "fl3", "--allocators",
                        "pinv", "--duration", "1", "--no-progress"], capture_output=True,
                       text=True, env={**os.environ, "PYTHONIOENCODING": "ascii"},
                       timeout=300)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert "pinv" in p.stdout


def test_the_sampled_rate_scan_survives_an_overflowing_discretisation():
    """Issue 25, newcomer run: `analyze fl3 --allocator nullspace --set
    motor.time_constant=0.05` raised LinAlgError in lowest_stable_rate (the ZOH of a
    0.01-Hz sample overflows)."""
    from tiltalloc.analysis.realloop import real_loop
    from tiltalloc.analysis.sampled import lowest_stable_rate, sampled_stable

    rl = real_loop(load_scenario("fl3", ["motor.time_constant=0.05"]), "nullspace")
    assert not sampled_stable(rl, 0.01)  # exp(A T) past the float range: not stable
    rate = lowest_stable_rate(rl)
    assert rate > 0.01 and sampled_stable(rl, rate)


# -- inputs like outputs ----------------------------------------------------------------------

def test_a_fifo_or_a_device_as_scenario_file_is_refused(tmp_path):
    """Issue 25, D5: a FIFO blocked forever; /dev/zero grew to 11.8 GB."""
    import os
    import subprocess
    import sys

    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    for path, what in ((fifo, "a FIFO"), ("/dev/zero", "a device")):
        p = subprocess.run([sys.executable, "-m", "tiltalloc", "simulate", str(path)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and what in _one_line(p.stderr), p.stderr


def test_a_scenario_file_past_the_size_cap_is_refused(tmp_path, run_cli):
    """Issue 25, D5: inputs are read under a 1 MiB cap."""
    from tiltalloc.alloc.io import MAX_INPUT_BYTES

    f = tmp_path / "big.toml"
    f.write_text('base = "fl3"\n' + "#" * (MAX_INPUT_BYTES + 10) + "\n")
    rc, _, err = run_cli("simulate", f, "--no-progress")
    assert rc == 2 and "MiB" in _one_line(err)


@pytest.mark.parametrize("line, key", [('[vehicle]\nmass = "2.0"', "vehicle.mass"),
                                       ('[controller]\ngains = "3,3,1"', "controller.gains"),
                                       ('[initial]\nomega = ["200", 200.0]', "initial.omega"),
                                       ('[reference]\nradius = "10"', "reference.radius"),
                                       ('[controller]\nsampled = "true"',
                                        "controller.sampled")])
def test_a_toml_string_is_not_a_number(tmp_path, run_cli, line, key):
    """Issue 25, D6: `mass = "2.0"` in a scenario file was accepted."""
    f = tmp_path / "s.toml"
    f.write_text(f'base = "fl3"\n{line}\n')
    rc, _, err = run_cli("simulate", f, "--no-progress")
    assert rc == 2 and key in _one_line(err) and "TOML string" in err
    # --set, whose values are all text, still parses them
    assert load_scenario("fl3", ["vehicle.mass=2.0"]).get("vehicle.mass") == 2.0


def test_scenarios_show_prints_toml_that_loads_and_refuses_what_simulate_refuses(
        tmp_path, run_cli):
    """Issue 25, D7: a name with a line break printed TOML that did not load; an unknown
    allocator showed without error."""
    f = tmp_path / "n.toml"
    f.write_text('base = "fl3"\nname = "a\\nb"\n')
    rc, out, err = run_cli("scenarios", "--show", f)
    assert rc == 0, err
    shown = tmp_path / "shown.toml"
    shown.write_text(out)
    assert load_scenario(shown).data == load_scenario(f).data
    bad = tmp_path / "al.toml"
    bad.write_text('base = "fl3"\n[allocator]\nname = "nope"\n')
    rc, _, err = run_cli("scenarios", "--show", bad)
    assert rc == 2 and "nope" in _one_line(err)


@pytest.mark.parametrize("args", [
    ["simulate", "fl3", "--csv", ""], ["simulate", "fl3", "--json", ""],
    ["compare", "fl3", "--allocators", "pinv", "--json", ""],
    ["analyze", "fl3", "--json", ""], ["scenarios", "--show", ""]])
def test_an_empty_path_is_bad_input(run_cli, args):
    """Issue 25, D2: `--csv ''` was silently no output; `scenarios --show ''` listed."""
    rc, out, err = run_cli(*args)
    assert rc == 2 and out == "" and "empty" in _one_line(err)


# -- sweep specs --------------------------------------------------------------------------------

SPEC = 'scenario = "fl3"\nallocators = ["pinv"]\nduration = 1.0\n'


@pytest.mark.parametrize("text, words", [
    (SPEC.encode() + b"# \xff\xfe\n", ["not UTF-8"]),
    (b'scenario = 3\nallocators = ["pinv"]\n', ["scenario = 3", "string"]),
    (SPEC.encode() + b'[grid]\n"vehicle.mass" = { start = 0.5, stop = 2.0, '
                     b'num = 2000000000 }\n', ["num", "ceiling"]),
    (SPEC.encode() + b'[grid]\n"vehicle.mass" = { start = 0.5, stop = 2.0, '
                     b'num = 3000000 }\n', ["num", "ceiling"]),
    (SPEC.encode() + b'samples = 1000000000000\n[random]\n'
                     b'"vehicle.mass" = { uniform = [0.9, 1.1] }\n', ["samples", "ceiling"]),
    (SPEC.replace("1.0", "1e12").encode(), ["ceiling", "steps"]),
    (SPEC.encode() + b'[grid]\n"sim.dt" = [0.01, 1e-10]\n', ["ceiling", "steps"]),
])
def test_a_bad_sweep_spec_is_one_line_before_any_run(tmp_path, run_cli, text, words):
    """Issue 25, D8 and D3: UnicodeDecodeError, TypeError, ArrayMemoryError, 200 s of
    validation, failed rows with exit 0."""
    spec = tmp_path / "s.toml"
    spec.write_bytes(text)
    rc, _, err = run_cli("sweep", spec, "--out", tmp_path / "o", "--no-progress")
    line = _one_line(err)
    assert rc == 2
    for w in words:
        assert w in line, (w, line)
    assert not list((tmp_path / "o").glob("part-*"))


def test_a_spec_file_name_with_an_equals_sign_is_a_file(tmp_path, run_cli):
    """Issue 25, D8 (cosmetic): `we=ird.toml` was parsed as TOML text; a directory was
    "no such file"."""
    from tiltalloc.analysis.sweep import load_spec

    spec = tmp_path / "we=ird.toml"
    spec.write_text(SPEC)
    assert load_spec(spec).allocators == ("pinv",)
    assert load_spec(str(spec)).allocators == ("pinv",)
    rc, _, err = run_cli("sweep", tmp_path, "--out", tmp_path / "o", "--no-progress")
    assert rc == 2 and "directory" in _one_line(err)


@pytest.mark.parametrize("banner", [b"", b"SSH-2.0-OpenSSH_9.6\r\n" * 4])
def test_a_scheduler_address_that_is_not_dask_is_one_line(tmp_path, run_cli, banner):
    """Issue 25, D8: `--scheduler` at a service that is not a Dask scheduler gave
    ArrayMemoryError (or hung)."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    conns = []

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            conns.append(c)
            if banner:
                c.sendall(banner)

    threading.Thread(target=serve, daemon=True).start()
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    addr = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    try:
        rc, _, err = run_cli("sweep", spec, "--out", tmp_path / "o", "--scheduler", addr,
                             "--no-progress")
    finally:
        srv.close()
        for c in conns:
            c.close()
    assert rc == 2 and addr in _one_line(err) and "Dask scheduler" in err


# -- ceilings before any run -------------------------------------------------------------------

def test_compare_over_the_ceiling_is_bad_input_before_any_run(run_cli):
    """Issue 25, D3: `compare --duration 1e12` exited 1 after starting; the API returned."""
    from tiltalloc.analysis.compare import compare

    rc, out, err = run_cli("compare", "fl3", "--allocators", "pinv,qp", "--duration", "1e12",
                           "--no-progress")
    assert rc == 2 and out == "" and "ceiling" in _one_line(err)
    with pytest.raises(ConfigError, match="ceiling"):
        compare("fl3", ["pinv"], duration=1e12)


# -- the API: a wrong type is a TypeError naming what is accepted --------------------------------

@pytest.mark.parametrize("kw", [{"overrides": [1]}, {"overrides": "vehicle.mass=2"},
                                {"overrides": {1: 2}}, {"duration": "10"}, {"dt": "0.01"},
                                {"every": 1.5}])
def test_simulate_wrong_argument_types_are_type_errors(kw):
    """Issue 25, D18."""
    with pytest.raises(TypeError, match="expected"):
        simulate("fl3", **kw)


@pytest.mark.parametrize("allocators", ["pinv", [1], "pinv,qp"])
def test_compare_wrong_allocators_are_type_errors(allocators):
    """Issue 25, D18: `compare("fl3", "pinv")` looked up allocator 'p'."""
    from tiltalloc.analysis.compare import compare

    with pytest.raises(TypeError, match="expected"):
        compare("fl3", allocators, duration=0.1)


@pytest.mark.parametrize("obj", [lambda p: 0, type("Plain", (), {}), dict])
def test_register_refuses_what_is_not_an_allocator(obj):
    """Issue 25, D18: register("x") accepted a lambda, a plain class and dict."""
    from tiltalloc.alloc.allocators import available_allocators, register

    with pytest.raises(TypeError, match="Allocator"):
        register("round3-not-an-allocator")(obj)
    assert "round3-not-an-allocator" not in available_allocators()


# -- a newcomer's run -----------------------------------------------------------------------------

def test_an_unknown_section_is_named_plainly(tmp_path, run_cli):
    """Issue 25, newcomer run: `unknown section ['vehicel']` (a Python list repr)."""
    f = tmp_path / "typo.toml"
    f.write_text('base = "fl3"\n[vehicel]\nmass = 1.0\n')
    rc, _, err = run_cli("simulate", f, "--no-progress")
    line = _one_line(err)
    assert rc == 2 and "unknown section [vehicel]" in line and "['" not in line


def test_a_sweep_summary_reads_right_and_draws_no_bar_into_a_file(tmp_path, run_cli):
    """Issue 25, newcomer run: the progress bar went to a stderr that is a file; the header
    ran two columns together (`offsetunrecovered`); "batches of 433" for 160 runs."""
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace('["pinv"]', '["pinv", "nullspace"]'))
    rc, out, err = run_cli("sweep", spec, "--out", tmp_path / "o", "--scheduler",
                           "inprocess")  # no --no-progress: stderr is not a terminal here
    assert rc == 0 and err == ""
    header = next(ln for ln in out.splitlines() if ln.startswith("verdicts:"))
    assert header.split()[1:] == ["tracks", "drifts", "saturates", "offset", "unrecovered",
                                  "diverges", "failed"]
    assert "2 of 2 runs written" in out and "batches of 2," in out


# -- hypothesis: the sweep spec and the analyze options ---------------------------------------
# every outcome is exit 0, exit 1 with a reason, or exit 2 with one line; never a traceback

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _allowed(rc: int, err: str) -> None:
    assert "Traceback" not in err, err
    if rc == 0:
        return
    assert rc in (1, 2), (rc, err)
    lines = err.strip().splitlines()
    assert lines, "exit without a reason"
    if rc == 2:
        assert len(lines) == 1, err


# keys whose values keep a valid run short (no sim.duration / sim.dt: a drawn 1e6 s run would
# be a valid, long sweep), plus misspelt and foreign ones
_AXIS_KEYS = ["vehicle.mass", "controller.gains", "plant.saturation", "initial.position",
              "limits.omega_min", "reference.speed", "noise.seed", "allocator.name",
              "vehicle.mas", "", "sim.every"]
_junk = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                  st.floats(allow_nan=False), st.text(max_size=6),
                  st.lists(st.floats(-3, 3), max_size=3))
_axis_value = st.one_of(
    st.lists(st.one_of(st.floats(0.5, 2.0), st.sampled_from(["clip", "clamp", "x"]),
                       st.lists(st.floats(-1, 1), min_size=2, max_size=2), _junk),
             max_size=3),
    st.fixed_dictionaries({"start": st.floats(0.5, 2.0), "stop": st.floats(0.5, 2.0),
                           "num": st.one_of(st.integers(-1, 3),
                                            st.sampled_from([2 * 10**9, 10**5]))}),
    st.dictionaries(st.sampled_from(["uniform", "normal", "choice", "offset", "gauss"]),
                    st.one_of(st.lists(st.floats(0.5, 2.0), max_size=3), st.booleans(),
                              _junk), max_size=2),
    _junk)


@st.composite
def _sweep_specs(draw):
    from tiltalloc.alloc.scenario import _toml_key, _toml_value

    top = {}
    if draw(st.integers(0, 9)):
        top["scenario"] = draw(st.one_of(st.sampled_from(["fl3", "gait", "fl4", "nope",
                                                          "x.toml"]), _junk))
    if draw(st.integers(0, 9)):
        top["allocators"] = draw(st.one_of(
            st.lists(st.sampled_from(["pinv", "nullspace", "qp", "gait", "nope"]),
                     min_size=0, max_size=2), _junk))
    top["duration"] = draw(st.one_of(st.floats(0.01, 0.05), st.sampled_from([0, -1, 1e12]),
                                     _junk))
    for k in draw(st.lists(st.sampled_from(["seed", "samples", "sampels"]), max_size=2)):
        top[k] = draw(st.one_of(st.integers(-1, 3), st.sampled_from([10**12]), _junk))
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in top.items() if v is not None]
    for table in draw(st.lists(st.sampled_from(["set", "grid", "random"]), max_size=3,
                               unique=True)):
        lines.append(f"[{table}]")
        for key in draw(st.lists(st.sampled_from(_AXIS_KEYS), max_size=2, unique=True)):
            v = draw(_axis_value)
            if isinstance(v, dict):
                inner = ", ".join(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()
                                  if b is not None)
                lines.append(f"{_toml_key(key)} = {{ {inner} }}")
            elif v is not None and not (isinstance(v, list) and None in v):
                try:
                    lines.append(f"{_toml_key(key)} = {_toml_value(v)}")
                except TypeError:
                    pass
    text = "\n".join(lines) + "\n"
    if draw(st.integers(0, 5)) == 0:  # damage it
        cut = draw(st.integers(0, len(text)))
        text = text[:cut] + draw(st.text(max_size=4)) + text[cut:]
    return text


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(_sweep_specs())
def test_hypothesis_sweep_specs(tmp_path_factory, run_cli, text):
    """Issue 25 (Deliver): the random-TOML test extended to the sweep spec."""
    d = tmp_path_factory.mktemp("hyp-spec")
    spec = d / "s.toml"
    spec.write_text(text, encoding="utf-8", errors="surrogatepass")
    rc, out, err = run_cli("sweep", spec, "--out", d / "o", "--scheduler", "inprocess",
                           "--no-progress")
    _allowed(rc, err)


_ANALYZE_SETS = st.one_of(
    st.sampled_from(["motor.time_constant=0.05", "controller.gains=-1,3,1",
                     "controller.gains=3,3,1", "reference.speed=1e308", "vehicle.mass=x",
                     "reference.kind=fourier", "controller.rate=50", "vehicle.mass=0.9",
                     "limits.omega_min=10", "=", "vehicel.mass=1"]),
    st.text(max_size=10))


@pytest.mark.slow  # a valid draw runs the whole analysis (10-60 s)
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(["fl3", "gait", "fl4", "ellipse", "nope", ""]),
       st.one_of(st.none(), st.sampled_from(["pinv", "nullspace", "qp", "gait", "wpinv",
                                             "nope", ""])),
       st.lists(_ANALYZE_SETS, max_size=2))
def test_hypothesis_analyze_options(run_cli, scenario, allocator, sets):
    """Issue 25 (Deliver): the --set grammar test extended to the analyze options."""
    args = ["analyze", scenario, "--quiet", "--no-gain-scan"]  # the scan: test_floquet
    if allocator is not None:
        args += ["--allocator", allocator]
    for s in sets:
        args += ["--set", s]
    rc, out, err = run_cli(*args)
    _allowed(rc, err)


# -- set-up messages and a full disk ------------------------------------------------------------

_NO_LOCATOR = """
import sys
import numba.core.caching as c
# numba with no cache locator but NUMBA_CACHE_DIR's, itself unset: a read-only install used
# by an account whose cache directory cannot be written (the toolkit falls back, warning)
c.CacheImpl._locator_classes = [c.UserProvidedCacheLocator]
from tiltalloc.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_read_only_install_keeps_a_bad_input_error_to_one_line(tmp_path):
    """Issue 25, D21: the cache warning came before each one-line error (two lines), and
    analyze added two matplotlib lines about its config directory."""
    import os
    import subprocess
    import sys

    home = tmp_path / "home"
    home.mkdir()
    home.chmod(0o500)  # no .config, .cache may be made there (root ignores it: see below)
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("NUMBA", "MPL", "XDG"))}
    env.update(TMPDIR=str(tmp_path), HOME=str(home))
    try:
        for args in (["simulate", "fl3", "--set", "vehicle.mass=x"],
                     ["analyze", "fl3", "--set", "vehicle.mass=x"]):
            p = subprocess.run([sys.executable, "-c", _NO_LOCATOR, *args], env=env,
                               capture_output=True, text=True, cwd=tmp_path, timeout=600)
            assert p.returncode == 2
            assert "vehicle.mass" in _one_line(p.stderr)
    finally:
        home.chmod(0o700)


def test_a_full_disk_during_report_is_one_line(run_cli, monkeypatch, tmp_path):
    """Issue 25, D16: a full disk during `report` gave an OSError traceback.  Here the
    report's build raises ENOSPC, as any of its writes does on a full disk (a real full
    file system needs a mount this suite does not make)."""
    import errno
    import os

    import tiltalloc.reports.report as R

    def full(out, **kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out))

    monkeypatch.setattr(R, "build_report", full)
    rc, _, err = run_cli("report", "--quick", "--out", tmp_path / "r.pdf")
    assert rc == 1 and "No space left on device" in _one_line(err)
    assert not (tmp_path / "r.pdf").exists()


_LATE = """
import os, signal, sys
import tiltalloc.cli as c

def main():
    print("the output, written")
    sys.stdout.flush()
    os.kill(os.getpid(), signal.{sig})  # after main's own handlers are gone
    return 0

c.main = main
c.run()
"""


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_just_after_the_output_still_says_interrupted(sig, code):
    """Issue 25, D17: a signal that arrived just after the output was written ended the
    process with no message."""
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _LATE.format(sig=sig)], capture_output=True,
                       text=True, timeout=120, preexec_fn=default_signals)
    assert p.returncode == code, (p.returncode, p.stderr)
    assert p.stdout == "the output, written\n"
    assert _one_line(p.stderr) == "tiltalloc: interrupted"


def test_analyze_says_each_stage_on_a_terminal_and_nothing_into_a_file(monkeypatch, capsys):
    """Issue 25, newcomer run: with a Fourier path and motor lag ``analyze`` ran for minutes
    and said nothing (measured for ``ellipse --set motor.time_constant=0.05``: 88 s of CPU
    in the Floquet analysis, then the drift analysis unfinished after 92 s more; 25 min of
    wall on the loaded machine).  On a terminal each analysis now says when it
    starts, on stderr; into a file or a pipe (a log, a test) nothing changes."""
    import io
    import sys

    from tiltalloc.analysis import cli as A

    calls: list[str] = []
    for name in ("floquet_with_margins", "null_drift", "linear_analysis",
                 "saturation_analysis", "drift_analysis"):
        monkeypatch.setattr(A, name, lambda *a, _n=name, **k: calls.append(_n) or _n)
    stages: list[str] = []
    A.analyze("fl3", stage=stages.append)
    # each stage is announced before its analysis runs, in the order they run
    assert [s.split(" (")[0] for s in stages] == [
        "the Floquet analysis: the orbit, its margins, the whole-input gain scan",
        "the null-space drift: the slow flow against 30 simulated periods",
        "the linear analysis", "the saturation analysis", "the drift analysis"]
    assert calls == ["floquet_with_margins", "null_drift", "linear_analysis",
                     "saturation_analysis", "drift_analysis"]
    stages.clear()
    A.analyze("ellipse", gain_scan=False, stage=stages.append)  # no circle: three analyses
    assert stages[0] == "the Floquet analysis: the orbit, its margins"
    assert stages[1].startswith("the null-space drift")
    assert stages[2].startswith("the drift analysis") and len(stages) == 3

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert A._stage_printer() is None  # a file: nothing
    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    A._stage_printer()("the drift analysis")
    assert tty.getvalue().startswith("analyze: the drift analysis ... (0 s so far)")
