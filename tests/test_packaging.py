"""The distribution holds the whole package, and the suite runs against an installed copy.

Issue 19: without the old ``__path__`` extension, a package left out of pyproject's list
would be missing from the wheel only (the source checkout would still import it), so the
built wheel is checked against the folders.  Then ``python -m pytest`` runs from a fresh
copy of the checkout with a non-editable and with an editable install, each in a new venv
that sees this environment's dependencies but not its tiltalloc.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# source folder -> the package name it installs as (pyproject's package-dir)
LAYERS = {"tiltalloc": "tiltalloc", "alloc": "tiltalloc.alloc",
          "analysis": "tiltalloc.analysis", "reports": "tiltalloc.reports"}

pytestmark = pytest.mark.slow  # builds a wheel and two venvs: about a minute


def _tracked(root: Path) -> list[str]:
    """The checkout's files as a clone has them, plus new files not yet committed."""
    if (root / ".git").exists() and shutil.which("git"):
        out = subprocess.run(["git", "ls-files", "-z", "-co", "--exclude-standard"], cwd=root,
                             capture_output=True, check=True).stdout.decode()
        return sorted(f for f in out.split("\0") if f and (root / f).is_file())
    skip = {".git", "build", "dist", "__pycache__", ".pytest_cache"}
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()
                  and not skip.intersection(p.relative_to(root).parts)
                  and p.suffix not in (".pyc", ".nbi", ".nbc"))


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> tuple[Path, list[str]]:
    """A fresh copy of the checkout (no build/, no caches, no compiled kernels)."""
    dst = tmp_path_factory.mktemp("clone") / "tiltalloc"
    files = _tracked(ROOT)
    for f in files:
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    return dst, files


def _pip(*args: str, cwd: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
                       cwd=cwd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]


@pytest.fixture(scope="module")
def wheel(checkout, tmp_path_factory) -> Path:
    src, _ = checkout
    out = tmp_path_factory.mktemp("wheel")
    _pip("wheel", "--no-deps", "-q", "-w", str(out), str(src), cwd=src)
    (whl,) = out.glob("tiltalloc-*.whl")
    return whl


def test_the_wheel_holds_every_package_module_and_data_file(checkout, wheel):
    _, files = checkout
    names = set(zipfile.ZipFile(wheel).namelist())
    expected, packages = set(), set()
    for f in files:
        top, _, rest = f.partition("/")
        if top not in LAYERS or not rest:
            continue
        installed = LAYERS[top].replace(".", "/") + "/" + rest
        expected.add(installed)
        if rest.endswith("__init__.py") or rest == "__init__.py":
            packages.add(installed.rsplit("/", 1)[0].replace("/", "."))
    missing = sorted(expected - names)
    assert not missing, ("not in the wheel (add the package to [tool.setuptools] packages, "
                         "or the files to package-data):\n" + "\n".join(missing))
    # the folders every layer has today, so that an empty glob cannot pass
    for must in ("tiltalloc/alloc/scenarios/fl3.toml", "tiltalloc/reports/templates/report.typ",
                 "tiltalloc/alloc/loops/__init__.py", "tiltalloc/pytest_plugin.py"):
        assert must in names
    assert {"tiltalloc", "tiltalloc.alloc", "tiltalloc.analysis", "tiltalloc.reports"} <= packages
    # and each is a package of pyproject's list: setuptools would otherwise still ship a
    # forgotten one's files, as package data (deprecated, with a warning only)
    import tomllib

    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert sorted(packages - set(listed["packages"])) == [], "missing from pyproject's packages"
    assert sorted(set(listed["packages"]) - packages) == [], "listed, but no such folder"
    # one namespace: nothing but tiltalloc and its metadata at the wheel's top level
    tops = {n.split("/", 1)[0] for n in names}
    assert all(t == "tiltalloc" or t.startswith("tiltalloc-") for t in tops), tops


def test_the_version_has_one_source(wheel):
    import tiltalloc
    import tiltalloc.alloc

    assert wheel.name.startswith(f"tiltalloc-{tiltalloc.__version__}-")
    assert tiltalloc.alloc.__version__ == tiltalloc.__version__


# --- python -m pytest from a fresh copy, against an installed tiltalloc ----------------------

PROBE = '''
import sys
from pathlib import Path

import tiltalloc
import tiltalloc.alloc.errors as E


def test_the_installed_package_is_the_one_imported(tiltalloc_scenario):
    where = Path(tiltalloc.alloc.__file__).resolve()
    assert where == Path({expect!r}).resolve(), where
    assert "alloc" not in sys.modules and "tiltalloc.tiltalloc" not in sys.modules
    try:
        import alloc  # noqa: F401
    except ImportError:
        pass
    else:
        raise AssertionError("the source folder alloc/ imports as a second package")
    assert tiltalloc.ConfigError is E.ConfigError
    assert tiltalloc_scenario.name == "fl3"  # the plugin's fixture, from the entry point
'''


def _venv(path: Path) -> Path:
    """A venv without tiltalloc that sees this environment's other packages."""
    venv.create(path, with_pip=False)
    py = path / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                                "['purelib'])"], capture_output=True, text=True,
                               check=True).stdout.strip())
    deps = path / "deps"
    deps.mkdir()
    here = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    for d in here:
        for entry in Path(d).iterdir():
            n = entry.name.lower()
            if "tiltalloc" in n or entry.suffix == ".pth" or (deps / entry.name).exists():
                continue
            (deps / entry.name).symlink_to(entry)
    (site / "_deps.pth").write_text(str(deps) + "\n")
    return py


def _env() -> dict[str, str]:
    """The environment a user's shell has: the cwd goes first on sys.path (this suite's
    conftest sets PYTHONSAFEPATH for its own children, which would hide the shadowing)."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}


def _run_probe(src: Path, py: Path, expect: Path) -> None:
    (src / "tests" / "test_probe_install.py").write_text(PROBE.format(expect=str(expect)))
    small = "tests/test_core_model.py"
    env = _env()
    p = subprocess.run([str(py), "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        "tests/test_probe_install.py", small], cwd=src, env=env,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:]
    assert " passed" in p.stdout and "failed" not in p.stdout


def test_python_m_pytest_runs_from_a_copy_with_a_non_editable_install(checkout, wheel,
                                                                       tmp_path):
    src, _ = checkout
    py = _venv(tmp_path / "venv")
    _pip("--python", str(py), "install", "--no-deps", "-q", str(wheel), cwd=tmp_path)
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], capture_output=True, text=True,
                          check=True).stdout.strip()
    _run_probe(src, py, Path(site) / "tiltalloc" / "alloc" / "__init__.py")


def test_python_m_pytest_runs_from_a_copy_with_an_editable_install(checkout, tmp_path):
    src, _ = checkout
    py = _venv(tmp_path / "venv")
    _pip("--python", str(py), "install", "--no-deps", "-q", "-e", str(src), cwd=tmp_path)
    _run_probe(src, py, src / "alloc" / "__init__.py")  # the finder maps the copy's alloc/


def test_without_an_install_the_suite_says_how_to_install(checkout, tmp_path):
    src, _ = checkout
    py = _venv(tmp_path / "venv")
    p = subprocess.run([str(py), "-m", "pytest", "-q", "tests/test_core_model.py"], cwd=src,
                       capture_output=True, text=True, timeout=300, env=_env())
    assert p.returncode != 0
    assert "install the package first: pip install -e ." in p.stdout + p.stderr
