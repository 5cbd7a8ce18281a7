"""The README's examples run as written and print what the README shows."""

import re
from pathlib import Path

import pytest
import readme_examples as RX  # tests/ is on sys.path (pytest's rootdir import)

README = Path(__file__).resolve().parents[1] / "README.md"


def test_python_examples_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "False" in out  # the user's allocator ran in the Python loop


def test_quick_start_is_what_ci_runs():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    test_cmd = 'pip install ".[test]" && python -m pytest -q -n auto'
    assert test_cmd in text and test_cmd in ci


# --- every usage example prints what the README shows --------------------------------------

EXAMPLES = RX.examples()


def test_examples_are_found():
    cmds = [e.command for e in EXAMPLES]
    assert len(cmds) >= 6
    assert all(c.startswith("tiltalloc ") for c in cmds)
    # not the install commands, the synopsis or the development how-to
    assert not any("pip" in c or "SCENARIO" in c or "pytest" in c for c in cmds)
    assert {c.split()[1] for c in cmds} >= {"simulate", "compare", "analyze", "report"}
    assert all(e.expected for e in EXAMPLES)  # each shows its output


# the quick report (22 pages): the longest example by far, 54 s measured under load
_SLOW_EXAMPLES = ("report",)


@pytest.mark.parametrize("ex", [
    pytest.param(e, marks=[pytest.mark.slow] if e.args()[0] in _SLOW_EXAMPLES else [])
    for e in EXAMPLES], ids=[f"README.md:{e.line}" for e in EXAMPLES])
def test_readme_example_prints_what_the_readme_shows(ex, tmp_path, monkeypatch, run_cli):
    """In this process, through ``main()``, in an empty directory with the examples'
    environment (``readme_examples.run`` starts a process, for the maintainer's script)."""
    monkeypatch.chdir(tmp_path)
    for k, v in RX.ENV_SET.items():
        monkeypatch.setenv(k, v)
    for k in RX.ENV_UNSET:
        monkeypatch.delenv(k, raising=False)
    rc, out, err = run_cli(*ex.args())
    assert rc == 0, out + err
    why = RX.compare(ex.expected, out.splitlines())
    assert why is None, (f"README.md:{ex.line} `{ex.command}` prints something else; see "
                         f"`python tests/readme_examples.py --diff`:\n{why}")


def test_comparison_rules():
    # timing fields are masked, spacing and blank lines do not count
    assert RX.compare(["a at 1.8 M steps/s", "", "wrote x in 3.0 s"],
                      ["a   at 2.5 M steps/s", "wrote x in 11.2 s"]) is None
    assert RX.compare(["a at 1.8 M steps/s"], ["a at 719 k steps/s"]) is None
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
