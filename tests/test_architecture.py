"""The architecture holds: layering, one namespace, loop specs, the reference family.

The regression reference for the refactor is the code before it: ``data/previous_main.json``
was written by ``data/make_previous_main.py`` from a checkout of commit 13c0486.
"""

from __future__ import annotations

import ast
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltalloc.alloc import ConfigError, FourierReference, load_scenario, simulate
from tiltalloc.alloc.loops import LOOPS
from tiltalloc.alloc.references import kernel as RK

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"

# --- layering ------------------------------------------------------------------------------

# layer folder -> the layers it may not import (by module or by import string)
LAYERS = {"alloc": ("analysis", "reports", "tiltalloc.cli", "tiltalloc.testing"),
          "analysis": ("reports", "tiltalloc.cli", "tiltalloc.testing"),
          "reports": ("tiltalloc.cli", "tiltalloc.testing")}


def _forbidden(name: str, banned: tuple[str, ...]) -> bool:
    for b in banned:
        full = b if b.startswith("tiltalloc.") else f"tiltalloc.{b}"
        if name == full or name.startswith(full + "."):
            return True
    return False


def _imports_of(path: Path, root: Path = ROOT):
    """Every module a file imports, and every string that names a tiltalloc module (``path``
    lies in a layer folder of ``root``)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = {"alloc": "tiltalloc.alloc", "analysis": "tiltalloc.analysis",
           "reports": "tiltalloc.reports"}[path.relative_to(root).parts[0]]
    here = ".".join([pkg, *path.relative_to(root).parts[1:-1]])
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield node.lineno, mod
            for a in node.names:
                yield node.lineno, f"{mod}.{a.name}"
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            v = node.value
            if v.startswith(("tiltalloc.", "alloc.", "analysis.", "reports.")) and " " not in v:
                yield node.lineno, v if v.startswith("tiltalloc.") else f"tiltalloc.{v}"


def test_no_layer_imports_a_layer_above_it():
    bad = []
    for layer, banned in LAYERS.items():
        for path in sorted((ROOT / layer).rglob("*.py")):
            for line, name in _imports_of(path):
                if _forbidden(name, banned):
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "layering broken:\n" + "\n".join(bad)


def test_the_layering_check_sees_a_violation(tmp_path):
    """The check above can fail: an import string reaching up is caught.  The probe is a
    layer folder of its own under ``tmp_path``, not a file in the source tree, where tests
    running beside this one (xdist) would find it."""
    f = tmp_path / "alloc" / "_layering_probe.py"
    f.parent.mkdir()
    f.write_text('import importlib\nM = importlib.import_module("tiltalloc.reports.report")\n')
    found = [n for _, n in _imports_of(f, tmp_path) if _forbidden(n, LAYERS["alloc"])]
    assert found == ["tiltalloc.reports.report"]


def test_no_module_named_like_a_layer_is_installed():
    """Only the tiltalloc namespace lands in site-packages (pyproject's package list)."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert all(p == "tiltalloc" or p.startswith("tiltalloc.") for p in cfg["packages"])
    assert cfg["package-dir"]["tiltalloc.alloc"] == "alloc"


def test_import_tiltalloc_is_lazy():
    code = ("import sys, tiltalloc; print(sorted(m for m in ('numba', 'scipy', 'control', "
            "'matplotlib', 'cvxpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("cmd", [["simulate", "fl3", "--duration", "0.5", "--no-progress"],
                                 ["analyze", "fl3", "--set", "sim.duration=1",
                                  "--no-gain-scan"]])
def test_user_folders_named_like_layers_do_not_shadow_ours(tmp_path, cmd):
    for name in ("analysis", "reports", "alloc"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("raise ImportError('the user one')\n")
    (tmp_path / "analysis.py").write_text("raise ImportError('the user one')\n")
    # the user's folder first on the path, then wherever this tiltalloc comes from
    pkg_root = Path(sys.modules["tiltalloc"].__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(pkg_root)]))
    r = subprocess.run([sys.executable, "-m", "tiltalloc", *cmd], capture_output=True,
                       text=True, cwd=tmp_path, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "the user one" not in r.stderr


# --- the paper's numbers did not move --------------------------------------------------------

PREVIOUS = json.loads((DATA / "previous_main.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(PREVIOUS))
def test_runs_agree_with_the_previous_main(key):
    ref = PREVIOUS[key]
    r = simulate(ref["scenario"], ref["allocator"], duration=ref["duration"],
                 overrides=ref["overrides"], every=ref["every"])
    assert r.status == ref["status"]
    idx = np.linspace(0, len(r.data) - 1, 21).astype(int)
    for col, old in ref["rows"].items():
        old = np.asarray(old)
        scale = max(np.max(np.abs(old)), 1e-300)  # relative to the column's size
        assert np.max(np.abs(r[col][idx] - old)) <= 1e-9 * scale, col
    for q in ("final_q1", "final_q2"):
        assert math.isclose(r.summary()[q], ref[q], rel_tol=1e-9, abs_tol=1e-9)


# --- the reference family ------------------------------------------------------------------

CIRCLE_AS_FOURIER = ["reference.kind=fourier", f"reference.period={2 * math.pi * 10 / 10}",
                     "reference.centre=10,0", "reference.cos_x=-10", "reference.sin_y=-10"]


@pytest.mark.parametrize("scenario, allocator", [("fl3", "pinv"), ("fl3", "nullspace"),
                                                 ("gait", "pinv"), ("fl4", "qp")])
def test_fourier_with_the_circles_coefficients_is_the_circle(scenario, allocator):
    a = simulate(scenario, allocator, duration=20.0, every=1)
    b = simulate(scenario, allocator, duration=20.0, every=1, overrides=CIRCLE_AS_FOURIER)
    assert a.columns == b.columns
    scale = np.maximum(np.max(np.abs(a.data), axis=0), 1e-300)
    assert np.max(np.abs(a.data - b.data) / scale) <= 1e-12


def _random_fourier(rng, K):
    coef = rng.normal(0.0, 1.0, (K, 4)) / np.arange(1, K + 1)[:, None] ** 2
    coef[0] += (-8.0, 0.0, 0.0, -5.0)  # a dominant ellipse keeps the path flyable
    return FourierReference(rng.uniform(3.0, 12.0), tuple(rng.normal(0, 3, 2)), coef)


def _references():
    rng = np.random.default_rng(8)
    return {"ellipse": load_scenario("ellipse").reference,
            "random K=3": _random_fourier(rng, 3), "random K=5": _random_fourier(rng, 5)}


@pytest.mark.parametrize("name", ["ellipse", "random K=3", "random K=5"])
def test_compiled_derivatives_agree_with_the_python_definition(name):
    ref = _references()[name]
    ref.check_flyable()
    RP = ref.kernel_parameters()
    rng = np.random.default_rng(3)
    out = np.zeros((5, 2))
    h = 1e-4
    for t in rng.uniform(-50.0, 500.0, 100):
        RK.evaluate(RP, t, 4, out)
        truth = ref.evaluate(t)
        scale = np.max(np.abs(truth), axis=1, keepdims=True) + 1.0
        assert np.max(np.abs(out - truth) / scale) <= 1e-11
        # and each derivative is the derivative of the row above (central differences)
        lo, hi = ref.evaluate(t - h), ref.evaluate(t + h)
        fd = (hi[:-1] - lo[:-1]) / (2 * h)
        assert np.max(np.abs(fd - truth[1:]) / scale[1:]) <= 1e-6
        # the acceleration's direction and its turn rate and acceleration
        beta, db, ddb = ref.acceleration_direction(t)
        cb, sb = RK.direction(out)
        assert math.isclose(cb, math.cos(beta), abs_tol=1e-12)
        assert math.isclose(sb, math.sin(beta), abs_tol=1e-12)
        assert math.isclose(RK.turn_rate(out), db, rel_tol=1e-10, abs_tol=1e-12)
        assert math.isclose(RK.turn_accel(out, db), ddb, rel_tol=1e-9, abs_tol=1e-10)
        assert math.isclose(RK.angle(RP, t, out), beta, rel_tol=0, abs_tol=1e-9)
        b_lo, db_lo, _ = ref.acceleration_direction(t - h)
        b_hi, db_hi, _ = ref.acceleration_direction(t + h)
        assert math.isclose((b_hi - b_lo) / (2 * h), db, rel_tol=1e-5, abs_tol=1e-7)
        assert math.isclose((db_hi - db_lo) / (2 * h), ddb, rel_tol=1e-4, abs_tol=1e-6)


def test_the_circles_gait_plan_is_the_papers_eq18():
    """On the circle the prescribed tilt is alpha = Omega t / (1 - r)."""
    r = simulate("gait", "pinv", duration=10.0, every=10)
    np.testing.assert_allclose(r["alpha"], r["t"] / 0.5, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_on_the_ellipse_nullspace_holds_the_split_and_pinv_drifts():
    runs = {a: simulate("ellipse", a, duration=2000.0, overrides=o) for a, o in
            (("pinv", []), ("nullspace", []), ("qp", ["limits.omega_min=20"]))}
    pinv, ns, qp = (runs[a] for a in ("pinv", "nullspace", "qp"))
    for r in runs.values():
        assert r.ok
        late = r["t"] >= 1000.0
        assert np.max(r["err"][late]) < 1e-3
    # the split angle: held near 0 by nullspace (it is periodic on the ellipse), drifting to
    # one thrust under pinv
    late = pinv["t"] >= 1500.0
    assert np.max(np.abs(ns["split"][late])) < 0.05
    assert np.mean(np.abs(pinv["split"][late])) > 0.3
    assert qp.summary()["min_omega"] >= 20.0 - 1e-9
    assert min(np.min(qp["omega1"]), np.min(qp["omega2"])) >= 20.0 - 1e-9


@pytest.mark.parametrize("sets, words", [
    (["reference.kind=fourier", "reference.sin_x=10,0", "reference.sin_y=0,5"],
     "acceleration vanishes"),
    (["reference.kind=fourier", "reference.cos_x=-10,1", "reference.sin_y=-10"],
     "equal length"),
    (["reference.kind=fourier", "reference.period=0", "reference.cos_x=-10",
      "reference.sin_y=-10"], "reference.period"),
    (["reference.kind=spiral"], "reference.kind"),
    (["reference.cos_x=-10"], "reference.cos_x"),
])
def test_bad_references_exit_2_with_one_line(run_cli, sets, words):
    with pytest.raises(ConfigError, match=words.split()[0]):
        load_scenario("fl3", sets)
    args = ["simulate", "fl3", "--duration", "1", "--no-progress"]
    for s in sets:
        args += ["--set", s]
    rc, _, err = run_cli(*args)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err


def test_every_loop_is_a_spec_with_named_state():
    """Every planar loop has its built-in scenario, state layout and columns; a loop family
    with its own simulator (the 3-D loop) names modules that hold its keys and its run, and
    a built-in scenario flies it."""
    import importlib

    from tiltalloc.alloc.scenario import builtin_scenarios

    for spec in LOOPS.values():
        assert spec.n_state == len(set(spec.state_names))
        if spec.runner:
            assert callable(importlib.import_module(spec.runner).simulate)
            keys = importlib.import_module(spec.keys)
            assert keys.KEYS and callable(keys.check)
            flying = [n for n in builtin_scenarios() if load_scenario(n).loop is spec]
            assert flying, f"no built-in scenario flies {spec.name}"
            continue
        assert spec.initial_state(load_scenario(spec.name).data["initial"]).shape == (
            spec.n_state,)
        assert spec.columns(("t",))[-2:] == ("split", "status")


def test_only_the_dispatch_branches_on_a_loop():
    """No module outside a loop's own compares a loop code or name with a literal loop."""
    import re

    pat = re.compile(r"(\.code\s*==|==\s*L\.(FL3|FL4|GAIT)\b|loop(\.name)?\s*==\s*[\"']"
                     r"(fl3|fl4|gait)[\"'])")
    bad = []
    for folder in ("alloc", "analysis", "reports", "tiltalloc"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("alloc", "loops"):
                continue
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if pat.search(line):
                    bad.append(f"{rel}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


# import name -> distribution name, where they differ
_DIST = {"control": "control", "distributed": "dask", "yaml": "pyyaml"}


def test_every_library_the_package_imports_is_a_dependency():
    """`pip install .` alone must run every command: a runtime import of a library that is
    only a test extra (pypdf in the report once) fails on a fresh machine."""
    import re
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = {re.split(r"[<>=\[ ;]", d, maxsplit=1)[0].lower() for d in cfg["dependencies"]}
    missing = []
    for folder in ("alloc", "analysis", "reports", "tiltalloc"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("tiltalloc", "testing") or rel.name == "pytest_plugin.py":
                continue  # pytest's own plugin and helpers: pytest is there by definition
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module] if isinstance(node, ast.ImportFrom) and not node.level
                         and node.module else [])
                for n in names:
                    top = n.split(".")[0]
                    if top in sys.stdlib_module_names or top == "tiltalloc":
                        continue
                    if _DIST.get(top, top).lower() not in deps:
                        missing.append(f"{rel}:{node.lineno} imports {n}")
    assert not missing, "not in [project] dependencies:\n" + "\n".join(missing)
