"""The command-line contract of design section 9."""

import csv

import pytest

from tiltalloc.cli import main


@pytest.mark.parametrize("args, what", [
    (["simulate", "nope"], "unknown scenario"),
    (["simulate", "fl3", "--allocator", "zzz"], "unknown allocator"),
    (["simulate", "fl3", "--set", "foo.bar=1"], "unknown key"),
    (["simulate", "fl3", "--set", "vehicle.mass=0"], "vehicle.mass"),
    (["simulate", "fl3", "--set", "vehicle.mass=-1"], "vehicle.mass"),
    (["simulate", "fl3", "--dt", "0"], "--dt"),
    (["simulate", "fl3", "--set", "sim.dt=0"], "sim.dt"),
    (["simulate", "fl3", "--set", "controller.gains=3,x,1"], "controller.gains"),
    (["simulate", "fl3", "--set", "controller.gains=3,3"], "controller.gains"),
    (["simulate", "fl3", "--set", "plant.saturation=soft"], "plant.saturation"),
    (["simulate", "fl3", "--set", "novalue"], "KEY=VALUE"),
])
def test_bad_input_exits_2_with_one_line(run_cli, args, what):
    rc, _, err = run_cli(*args)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and what in lines[0], err
    assert "accepted" in lines[0] or "expected" in lines[0] or "must" in lines[0] \
        or "available" in lines[0] or "takes" in lines[0]


def test_unknown_allocator_lists_available(run_cli):
    _, _, err = run_cli("simulate", "fl3", "--allocator", "zzz")
    assert "pinv" in err and "qp" in err


def test_simulate_writes_csv_in_contract_order(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["simulate", "fl3", "--duration", "1", "--csv", str(out), "--no-progress",
                 "--set", "vehicle.mass=1.0", "--set", "controller.gains=3,3,1"]) == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:11] == "t,x,y,vx,vy,omega1,omega2,alpha,x_ref,y_ref,err".split(",")
    assert len(rows) == 102
    text = capsys.readouterr().out
    assert "final error" in text and "steps/s" in text


def test_singular_run_reports_and_keeps_csv(tmp_path, run_cli):
    out = tmp_path / "sing.csv"
    rc, _, err = run_cli("simulate", "fl3", "--set", "initial.omega=0,0", "--csv", str(out))
    assert rc == 1
    assert "t = 0 s" in err and "singular" in err
    rows = list(csv.reader(out.open()))
    assert len(rows) == 2 and rows[0][0] == "t"


def test_scenarios_lists_everything(run_cli):
    rc, out, _ = run_cli("scenarios")
    assert rc == 0
    for word in ("fl3", "gait", "fl4", "pinv", "nullspace", "qp", "vehicle.mass", "sim.dt"):
        assert word in out


def test_simulate_json_is_strict_json(tmp_path):
    import json

    out = tmp_path / "run.json"
    assert main(["simulate", "gait", "--duration", "2", "--json", str(out), "--no-progress"]) == 0
    d = json.loads(out.read_text())  # would fail on NaN / Infinity tokens
    assert d["summary"]["scenario"] == "gait" and d["parameters"]["limits.omega_max"] == "inf"
    assert len(d["data"]["t"]) == 201 and d["columns"][:2] == ["t", "x"]


def test_unwritable_output_fails_before_running(tmp_path, run_cli):
    rc, out, err = run_cli("simulate", "fl3", "--csv", str(tmp_path / "missing" / "x.csv"))
    assert rc == 2 and "cannot write" in err and "steps" not in out
