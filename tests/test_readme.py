"""The README and docs/*.md: their examples run as written and print what the text shows, the
quick start is what CI runs, the links hold, and the generated scenario page is current."""

import importlib.util
import re
from pathlib import Path

import pytest
import readme_examples as RX  # tests/ is on sys.path (pytest's rootdir import)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = RX.pages()

#: the README starts short (issue 27): what the tool is, a picture, two commands, a tour, links
README_MAX_LINES = 150


def test_python_examples_run(capsys):
    ran = []
    for page in PAGES:
        for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S):
            exec(compile(code, str(page.relative_to(ROOT)), "exec"), {})
            ran.append(page.name)
    assert "README.md" in ran and "allocators.md" in ran
    out = capsys.readouterr().out
    assert "False" in out  # the user's allocator (docs/allocators.md) ran in the Python loop


def _quick_start() -> list[str]:
    """The indented command lines of the README's quick start."""
    text = README.read_text()
    block = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return [ln.strip() for ln in block.splitlines() if ln.startswith("    ") and ln.strip()]


def test_quick_start_is_what_ci_runs():
    cmds = _quick_start()
    # one installs and runs the main job, one installs and runs the tests
    assert cmds == ["pip install . && tiltalloc report",
                    'pip install ".[test]" && python -m pytest -q -n auto']
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if "pytest" in ln and not ln.lstrip().startswith("#")]
    assert ci == [cmds[1]]  # the same command, character for character


def test_the_readme_starts_short():
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; move the detail to docs/"


def test_relative_links_resolve():
    bad = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = target.split("#", 1)[0]
            if not (page.parent / path).exists():
                bad.append(f"{page.relative_to(ROOT)}: {target}")
    assert not bad, bad


def test_scenario_page_is_current():
    """docs/scenarios.md is generated from the key table; after a change of a key, run
    ``python docs/gen_scenarios.py``."""
    spec = importlib.util.spec_from_file_location("gen_scenarios",
                                                  ROOT / "docs" / "gen_scenarios.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    text = gen.render()
    assert gen.PAGE.read_text(encoding="utf-8") == text, \
        "docs/scenarios.md is stale: run python docs/gen_scenarios.py"
    # it is the key table: every key appears, with its unit
    from tiltalloc.alloc.scenario import SCENARIO_KEYS

    for key, f in SCENARIO_KEYS.items():
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| `{key}` |"))
        assert f.unit in row


# --- every usage example prints what its page shows ----------------------------------------

EXAMPLES = RX.examples()
# a command shown on two pages runs once and is compared with both
BY_COMMAND: dict[str, list] = {}
for _e in EXAMPLES:
    BY_COMMAND.setdefault(_e.command, []).append(_e)


def test_examples_are_found():
    cmds = [e.command for e in EXAMPLES]
    assert len(cmds) >= 6
    assert all(c.startswith("tiltalloc ") for c in cmds)
    # not the install commands, the synopsis, the tour or the development how-to
    assert not any("pip" in c or "SCENARIO" in c or "pytest" in c for c in cmds)
    assert {c.split()[1] for c in cmds} >= {"simulate", "compare", "analyze", "report"}
    assert all(e.expected for e in EXAMPLES)  # each shows its output
    pages = {e.page for e in EXAMPLES}
    assert {"README.md", "docs/cli.md", "docs/analysis.md", "docs/realism.md",
            "docs/vehicle3d.md"} <= pages


# the quick report (29 pages): the longest example by far, 63 s measured
_SLOW_EXAMPLES = ("report",)


@pytest.mark.parametrize("cmd", [
    pytest.param(c, marks=[pytest.mark.slow] if exs[0].args()[0] in _SLOW_EXAMPLES else [])
    for c, exs in BY_COMMAND.items()], ids=[exs[0].where for exs in BY_COMMAND.values()])
def test_example_prints_what_its_page_shows(cmd, tmp_path, monkeypatch, run_cli):
    """In this process, through ``main()``, in an empty directory with the examples'
    environment (``readme_examples.run`` starts a process, for the maintainer's script)."""
    monkeypatch.chdir(tmp_path)
    for k, v in RX.ENV_SET.items():
        monkeypatch.setenv(k, v)
    for k in RX.ENV_UNSET:
        monkeypatch.delenv(k, raising=False)
    exs = BY_COMMAND[cmd]
    rc, out, err = run_cli(*exs[0].args())
    assert rc == 0, out + err
    for ex in exs:
        why = RX.compare(ex.expected, out.splitlines())
        assert why is None, (f"{ex.where} `{ex.command}` prints something else; see "
                             f"`python tests/readme_examples.py --diff`:\n{why}")


def test_comparison_rules():
    # timing fields are masked, spacing and blank lines do not count
    assert RX.compare(["a at 1.8 M steps/s", "", "wrote x in 3.0 s"],
                      ["a   at 2.5 M steps/s", "wrote x in 11.2 s"]) is None
    # the speed's unit is fixed: any number in M steps/s, a slow run's included ...
    assert RX.compare(["a at 1.8 M steps/s"], ["a at 0.0317 M steps/s"]) is None
    assert RX.compare(["a at 1.8 M steps/s"], ["a at 5e-05 M steps/s"]) is None
    # ... but another unit is a difference
    assert RX.compare(["a at 1.8 M steps/s"], ["a at 719 k steps/s"]) is not None
    # anything else must be equal
    assert RX.compare(["final error 2.2e-07 m"], ["final error 2.3e-07 m"]) is not None
    assert RX.compare(["in 3 s (17 pages)"], ["in 4 s (16 pages)"]) is not None
    # "..." only where the README writes it: a whole line stands for any lines ...
    assert RX.compare(["a", "...", "d"], ["a", "b", "c", "d"]) is None
    assert RX.compare(["a", "...", "d"], ["a", "d"]) is None
    assert RX.compare(["a", "d"], ["a", "b", "d"]) is not None
    assert RX.compare(["a"], ["a", "b"]) is not None  # no silent cut at the end
    # ... and a trailing " ..." for the rest of one line
    assert RX.compare(["beyond it seen up to ..."], ["beyond it seen up to x3.76; more"]) is None
    assert RX.compare(["beyond it seen up to ;"], ["beyond it seen up to x3.76;"]) is not None
    # a comparison table's wall-clock columns are masked, the others are not
    head = ["          RMS tail  alloc med  alloc worst        speed  fallbacks  verdict"]
    row = "pinv       0.00254        2.3          3.4        0.263          0   drifts"
    other = "pinv       0.00254        9.9          8.8        1.999          0   drifts"
    assert RX.compare(head + [row], head + [other]) is None
    assert RX.compare(head + [row], head + [other.replace("0.00254", "0.00300")]) is not None


def test_examples_of_every_page_are_found():
    text = "intro\n\n    $ tiltalloc simulate fl3\n    out 1\n\n    out 2\n\nafter\n"
    (ex,) = RX.examples(text, "docs/x.md")
    assert ex.where == "docs/x.md:3" and ex.expected == ["out 1", "", "out 2"]
    assert [p.name for p in PAGES][0] == "README.md" and len(PAGES) > 5


def test_speed_is_always_in_m_steps_per_second():
    """The summary's speed keeps its unit whatever the load (the README test failed on a
    run that printed k steps/s)."""
    from tiltalloc.cli import _speed

    assert _speed(1.82e6, 10) == " at 1.82 M steps/s"
    assert _speed(7.19e5, 10) == " at 0.719 M steps/s"
    assert _speed(50.0, 10) == " at 5e-05 M steps/s"
    for sps in (50.0, 7.19e5, 1.82e6):
        assert RX.normalise([f"x{_speed(sps, 10)}"]) == ["x at <T> M steps/s"]
