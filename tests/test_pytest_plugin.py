"""The conformance battery and the pytest plugin, run as a user runs them (pytester).

Every inner session runs in a subprocess: in-process runs restore ``sys.modules`` afterwards,
and numpy's extension modules cannot be imported a second time in one process.

A correct allocator passes; each deliberately broken one fails exactly the check it breaks,
with a message giving the numbers; a bad ``--tiltalloc-allocator`` is a usage error; a
session that does not ask for the battery gets nothing from the plugin; the example in
examples/my_allocator passes as CI runs it.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_allocator"
# The inner sessions get the plugin as a user's do: pytest loads the installed entry point
# (test_the_fixtures checks it came from there); tmp dirs have no addopts blocking it.
PLUGIN = ("-p", "no:cacheprovider")

BROKEN = '''
import numpy as np

from tiltalloc import AllocationResult, Allocator, Status


def _finite(p):
    return bool(np.all(np.isfinite(p.B)) and np.all(np.isfinite(p.nu)))


def _det(G):
    return G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]


def _min_norm(B, nu):
    """The least-norm least-squares solution of B x = nu (B has two rows): B^T (B B^T)^-1 nu
    written out at full row rank (the battery steps it in the Python loop, ~10^4 calls a
    run, where lstsq took most of the time), lstsq below it."""
    G = B @ B.T
    det = _det(G)
    if det > 1e-12 * (G[0, 0] + G[1, 1]) ** 2:
        return B.T @ (np.array([G[1, 1] * nu[0] - G[0, 1] * nu[1],
                                G[0, 0] * nu[1] - G[1, 0] * nu[0]]) / det)
    return np.linalg.lstsq(B, nu, rcond=None)[0]


class Pinv(Allocator):
    """The minimum-norm inverse in numpy; claims nothing, and is right to."""

    def allocate(self, p):
        if not _finite(p):
            return AllocationResult(np.zeros(p.n), Status.NONFINITE)
        return AllocationResult(_min_norm(p.B, p.nu), Status.OK)


class IgnoresTilt(Pinv):
    """Solves with the propellers only: the tilt input stays 0."""

    def allocate(self, p):
        if not _finite(p) or p.n == 2:
            return super().allocate(p)
        u = np.zeros(3)
        u[:2] = _min_norm(p.B[:, :2], p.nu)
        return AllocationResult(u, Status.OK)


class NanOnSingular(Pinv):
    """Checks its input, but returns NaN when B B^T is singular."""

    def allocate(self, p):
        G = p.B @ p.B.T
        if _finite(p) and _det(G) <= 1e-12 * np.trace(G) ** 2:
            return AllocationResult(np.full(p.n, np.nan), Status.OK)
        return super().allocate(p)


class ClaimsLimits(Pinv):
    """Ignores its bounds, but claims to honour them."""

    honours_limits = True


class ClaimsSplit(Pinv):
    """Drifts as pinv does, but claims to hold the split."""

    holds_split = True
'''

BROKEN_NAMES = ("IgnoresTilt", "NanOnSingular", "ClaimsLimits", "ClaimsSplit")
LOOPS = ("fl3", "gait", "fl4")


def _check(nodeid: str) -> str:
    """``test_holds_split[fl3]`` from a battery item's node id."""
    return nodeid.rsplit("::", 1)[1]


class _Case:
    """One test item's outcome and report, read from a JUnit XML file."""

    def __init__(self, el):
        fail = el.find("failure")
        skip = el.find("skipped")
        self.failed, self.skipped = fail is not None, skip is not None
        self.passed = not (self.failed or self.skipped or el.find("error") is not None)
        node = fail if fail is not None else skip
        self.text = "" if node is None else (node.get("message", "") + "\n" + (node.text or ""))


def _junit(path: Path) -> dict[str, dict[str, _Case]]:
    """{class name: {item name: case}} of the battery classes in test_broken.py."""
    import xml.etree.ElementTree as ET

    out: dict[str, dict[str, _Case]] = {}
    for el in ET.parse(path).iter("testcase"):
        m = re.match(r"test_broken\.Test(\w+)$", el.get("classname", ""))
        if m:
            out.setdefault(m.group(1), {})[el.get("name")] = _Case(el)
    return out


@pytest.mark.slow  # the battery against each broken allocator in new sessions: 160 s under load
def test_each_broken_allocator_fails_exactly_the_check_it_breaks(pytester):
    pytester.makepyfile(broken=BROKEN)
    # two random starts per loop: enough to see the checks pass or fail, and quicker
    pytester.makepyfile(test_broken="from tiltalloc.testing import conformance\n"
                        "import broken\n" + "".join(
                            f"Test{n} = conformance(broken.{n}, starts=2)\n"
                            for n in BROKEN_NAMES))
    pytester.runpytest_subprocess(*PLUGIN, "--junitxml=battery.xml", "-q")
    every = _junit(pytester.path / "battery.xml")
    fails = {name: {k: c for k, c in cases.items() if c.failed}
             for name, cases in every.items()}
    assert set(every) == set(BROKEN_NAMES)
    tracking = {f"{c}[{lp}]" for lp in ("fl3", "fl4")
                for c in ("test_tracks_circle", "test_tracks_ellipse",
                          "test_converges_from_random_starts")}
    expected = {
        # tracking in the loops with a tilt input (and under a mass mismatch where it runs)
        "IgnoresTilt": tracking | {k for k, r in every["IgnoresTilt"].items() if not r.skipped
                                   and k.startswith("test_tracks_under_mass_mismatch[fl")},
        "NanOnSingular": {f"test_finite_on_degenerate_problems[{lp}-singular-B]"
                          for lp in LOOPS},
        "ClaimsLimits": {f"{c}[{lp}]" for lp in LOOPS
                         for c in ("test_respects_bounds_on_random_problems",
                                   "test_respects_limits_in_loop")},
        "ClaimsSplit": {"test_holds_split[fl3]", "test_holds_split[fl4]"},
    }
    for name, want in expected.items():
        assert set(fails.get(name, {})) == want, name

    def text(name, check):  # the failure's report, without pytest's "E   " margins
        return re.sub(r"(?m)^E +", "", fails[name][check].text)

    # the messages give the numbers: what was measured, the bound, when
    msg = text("IgnoresTilt", "test_tracks_circle[fl3]")
    assert re.search(r"fl3 \+ IgnoresTilt( does not track: position error [\d.e+-]+ m at t = "
                     r"[\d.]+ s exceeds tol = 0.001 m|: the run stopped at t = [\d.]+ s)", msg)
    msg = text("NanOnSingular", "test_finite_on_degenerate_problems[fl3-singular-B]")
    assert re.search(r"NanOnSingular: \d+ of 8 problems:\n\s+problem 0: u = \[nan, nan, nan\] "
                     r"is not finite \(status ok\); B = \[\[", msg)
    msg = text("ClaimsLimits", "test_respects_limits_in_loop[fl3]")
    assert re.search(r"omega1 \(limits.omega_min\): [\d.]+ at t = [\d.]+ s is below the bound "
                     r"40 by [\d.]+", msg)
    msg = text("ClaimsLimits", "test_respects_bounds_on_random_problems[gait]")
    assert re.search(r"ClaimsLimits claims to honour the limits but leaves the bounds on \d+ of "
                     r"200 random problems:\n\s+problem \d+: u\[\d\] = [-\d.e+]+ is", msg)
    msg = text("ClaimsSplit", "test_holds_split[fl4]")
    assert re.search(r"fl4 \+ ClaimsSplit does not hold the split: split angle [-+][\d.e-]+ rad "
                     r"at t = [\d.]+ s, \|.\| > max_angle = 0.001 rad", msg)
    # a claim not made is skipped, saying so
    sk = every["IgnoresTilt"]["test_holds_split[fl3]"]
    assert sk.skipped and "does not claim holds_split" in sk.text


@pytest.mark.parametrize("spec, what", [
    ("no_such_module_q:Mine", "cannot import module 'no_such_module_q'"),
    ("broken:Missing", "module 'broken' has no attribute 'Missing'"),
    ("broken:np", "broken:np is a module, not an Allocator"),
    ("not-registered", "unknown allocator 'not-registered'; registered: "),
    ("broken:", "empty module or name"),
])
def test_a_bad_allocator_spec_is_a_usage_error_naming_what_is_accepted(pytester, spec, what):
    pytester.makepyfile(broken=BROKEN)
    pytester.makepyfile(test_x="def test_x():\n    pass\n")
    res = pytester.runpytest_subprocess(*PLUGIN, f"--tiltalloc-allocator={spec}")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    err = res.stderr.str()
    assert f"ERROR: --tiltalloc-allocator={spec}: {what}" in err
    assert "accepted: a registered allocator name (e.g. pinv), package.module:Class or " \
           "package.module:NAME" in err
    assert "Traceback" not in err + res.stdout.str()


def test_a_session_that_does_not_ask_gets_nothing_from_the_plugin(pytester):
    pytester.makepyfile(test_plain="""
        import sys

        def test_nothing_heavy_was_imported():
            heavy = [m for m in ("numba", "scipy", "matplotlib", "tiltalloc.alloc",
                                 "tiltalloc.testing") if m in sys.modules]
            assert heavy == []

        def test_two():
            pass
    """)
    with_plugin = pytester.runpytest_subprocess(*PLUGIN, "-v")
    with_plugin.assert_outcomes(passed=2)
    out = with_plugin.stdout.str()
    assert "tiltalloc conformance" not in out and "tiltalloc-conformance" not in out
    ids = [pytester.runpytest_subprocess(*args, "--collect-only", "-q").stdout.lines
           for args in (PLUGIN, ("-p", "no:tiltalloc.pytest_plugin", "-p", "no:cacheprovider"))]
    assert [x for x in ids[0] if "::" in x] == [x for x in ids[1] if "::" in x]
    assert len([x for x in ids[0] if "::" in x]) == 2
    # the option is offered, not imposed
    assert "--tiltalloc-allocator=SPEC" in pytester.runpytest_subprocess(
        *PLUGIN, "--help").stdout.str()


def _collect(*args) -> list[str]:
    """Node ids the project's own session collects (in a fresh interpreter)."""
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
           *args]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=os.environ.copy(),
                         timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    return [line for line in out.stdout.splitlines() if "::" in line]


@pytest.mark.slow  # two collections of the whole suite in new processes: 30 s under load
def test_the_project_collects_the_same_tests_plus_the_battery():
    plain = _collect("-p", "no:tiltalloc.pytest_plugin")
    with_plugin = _collect()
    assert with_plugin == plain
    assert "tests/test_conformance.py::TestPinv::test_tracks_circle[fl3]" in plain
    # asked for, the battery comes on top, and only the battery
    asked = _collect("--tiltalloc-allocator=pinv")
    extra = [x for x in asked if x not in plain]
    assert asked[:len(plain)] == plain
    assert extra and all(x.startswith("tiltalloc-conformance[pinv]::TestConformance::test_")
                         for x in extra)
    assert {x.split("::")[-1] for x in extra} == {
        x.split("::")[-1] for x in plain if x.startswith("tests/test_conformance.py::TestPinv::")}


def test_a_module_that_registers_its_allocator_is_accepted_by_name(pytester):
    pytester.makepyfile(my_allocator=(EXAMPLE / "my_allocator.py").read_text())
    res = pytester.runpytest_subprocess(*PLUGIN, "--tiltalloc-allocator=my_allocator:held-rpi",
                                        "-k", "tracks_circle or degenerate", "-v")
    out = res.stdout.str()
    assert res.ret == 0, out
    assert ("tiltalloc conformance battery: held-rpi (loops fl3, gait, fl4; claims "
            "honours_limits=True, holds_split=True)") in out
    for lp in LOOPS:
        assert (f"tiltalloc-conformance[my_allocator:held-rpi]::TestConformance::"
                f"test_tracks_circle[{lp}] PASSED") in out
    res.assert_outcomes(passed=3 + 4 * 3)


def test_the_fixtures(pytester):
    pytester.makepyfile(test_fixtures="""
        import pytest
        from tiltalloc.testing import assert_tracks

        def test_default_scenario(tiltalloc_scenario):
            assert tiltalloc_scenario.name == "fl3"

        def test_the_plugin_came_from_the_entry_point(pytestconfig):
            loaded = {p.__name__: d.project_name
                      for p, d in pytestconfig.pluginmanager.list_plugin_distinfo()}
            assert loaded.get("tiltalloc.pytest_plugin") == "tiltalloc"

        @pytest.mark.parametrize("tiltalloc_scenario", ["gait", ("fl4", {"sim.dt": 0.005})],
                                 indirect=True)
        def test_run_on_the_parametrised_scenario(tiltalloc_scenario, tiltalloc_run):
            res = tiltalloc_run(allocator="pinv", duration=25.0)
            assert res.scenario.loop.name == tiltalloc_scenario.loop.name
            assert res.dt == tiltalloc_scenario.get("sim.dt")
            assert_tracks(res)

        def test_run_with_a_class_and_overrides(tiltalloc_run):
            from tiltalloc.alloc.allocators.builtin import ActiveSetQP
            res = tiltalloc_run("fl3", ActiveSetQP, {"limits.omega_min": 40.0}, duration=3.0)
            assert res.allocator == "qp"
            assert min(res["omega1"].min(), res["omega2"].min()) >= 40.0 * (1 - 1e-6)
    """)
    pytester.runpytest_subprocess(*PLUGIN).assert_outcomes(passed=5)


@pytest.mark.slow  # the example's whole battery in a new session: 86 s under load
def test_the_example_passes_as_ci_runs_it(pytester):
    """examples/my_allocator in place: a correct user allocator passes every check it is
    given -- the whole battery, with both claims -- and the example's own fixture tests."""
    # a user's project has its own configuration: an empty one, not this repository's
    # pyproject (whose addopts block the entry point for the project's own suite)
    ini = pytester.makeini("[pytest]\n")
    res = pytester.runpytest_subprocess(*PLUGIN, "-c", str(ini), "--rootdir", str(EXAMPLE),
                                        str(EXAMPLE), "-v", "-rs")
    out = res.stdout.str()
    assert res.ret == 0, out
    passed = set(re.findall(r"::TestHeldSplitRedistributed::(\w+)\[[^\]]*\] PASSED", out))
    assert passed == {"test_tracks_circle", "test_tracks_ellipse",
                      "test_converges_from_random_starts", "test_finite_on_random_problems",
                      "test_finite_on_degenerate_problems",
                      "test_respects_bounds_on_random_problems", "test_respects_limits_in_loop",
                      "test_holds_split", "test_tracks_under_mass_mismatch"}
    assert "SKIPPED" not in out  # the example claims both properties: every check runs
    assert "test_tracks_and_holds_the_split[fl3] PASSED" in out
    assert "test_keeps_omega_above_its_minimum PASSED" in out


def test_the_distribution_lists_every_package():
    """The wheel must hold every package the plugin imports (setuptools' list is explicit)."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = set()
    for name, folder in cfg["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((name, *rel)))
    assert found <= listed, sorted(found - listed)
