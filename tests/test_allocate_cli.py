"""``tiltalloc allocate FILE``: the problems of a .json/.toml/.npz file, solved (issue 20)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import tiltalloc
from tiltalloc.cli import main

RNG = np.random.default_rng(11)
B = RNG.normal(size=(4, 6))
NU = 2 * RNG.normal(size=4)
LO, HI = -np.ones(6), np.ones(6)


def run(*args):
    return subprocess.run([sys.executable, "-m", "tiltalloc", *args], capture_output=True,
                          text=True)


def test_json_one_problem_to_stdout(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"B": B.tolist(), "nu": NU.tolist(), "lo": LO.tolist(),
                             "hi": ["inf"] * 6, "epsilon": 1e-4}))
    assert main(["allocate", str(f)]) == 0
    out = json.loads(capsys.readouterr().out)
    ref = tiltalloc.allocate(B, NU, LO, np.full(6, np.inf), epsilon=1e-4)
    np.testing.assert_array_equal(out["u"], ref.u)
    assert out["status"] == ref.status.label and out["method"] == "qp"
    assert out["working_set"] == ref.working_set.tolist()


def test_toml_and_npz_stacked_with_method_and_out_file(tmp_path, capsys):
    N = 5
    Bs = RNG.normal(size=(N, 4, 6))
    nus = RNG.normal(size=(N, 4))
    ref = tiltalloc.allocate_many(Bs, nus, LO, HI, method="rpi")
    npz = tmp_path / "p.npz"
    np.savez(npz, B=Bs, nu=nus, lo=LO, hi=HI)
    out = tmp_path / "r.json"
    assert main(["allocate", str(npz), "--method", "rpi", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    got = json.loads(out.read_text())
    np.testing.assert_array_equal(got["u"], ref.u)
    assert got["status"] == ref.status_names and got["problems"] == N
    toml = tmp_path / "p.toml"
    toml.write_text(f'method = "pinv"\nB = {B.tolist()}\nnu = {NU.tolist()}\n')
    assert main(["allocate", str(toml), "--out", "-"]) == 0
    got = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(got["u"], np.linalg.pinv(B) @ NU, atol=1e-12)
    assert got["method"] == "pinv"


@pytest.mark.parametrize("content, name, what", [
    ("{}", "p.json", "missing key 'B'"),
    ('{"B": [[1, 2]], "nu": [1], "foo": 1}', "p.json", "unknown key 'foo'; accepted: B, nu"),
    ('{"B": [[1, 2]], "nu": [1], "lo": [0, 1], "hi": [1, 0]}', "p.json", "lo > hi at input 1"),
    ('{"B": [[1, 2]], "nu": [1, 2]}', "p.json", "nu must have shape (1,)"),
    ('{"B": [[1, 2]], "nu": [1], "lo": ["x", 0]}', "p.json", "is not a number"),
    ("{not json", "p.json", "cannot read"),
    ("B = 1", "p.txt", "unknown format .txt; accepted: .json, .toml, .npz"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, content, name, what):
    f = tmp_path / name
    f.write_text(content)
    assert main(["allocate", str(f)]) == 2
    err = capsys.readouterr()
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and what in lines[0], err.err
    assert err.out == ""


def test_missing_file_unknown_method_and_bad_out(tmp_path, capsys):
    assert main(["allocate", str(tmp_path / "none.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"B": [[1.0, 2.0]], "nu": [1.0]}))
    assert main(["allocate", str(f), "--method", "zzz"]) == 2
    assert "accepted: pinv, wpinv" in capsys.readouterr().err
    assert main(["allocate", str(f), "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_nonfinite_problem_is_written_and_exits_1(tmp_path):
    f = tmp_path / "p.json"
    f.write_text('{"B": [[1, 2], [3, 1]], "nu": [[1, 2], [3, Infinity]]}')  # Python's JSON
    out = tmp_path / "r.json"
    p = run("allocate", str(f), "--out", str(out))
    assert p.returncode == 1
    assert "1 of 2 problems not solved (nonfinite)" in p.stderr
    got = json.loads(out.read_text())
    assert got["status"] == ["ok", "nonfinite"]
    assert os.path.exists(out)
