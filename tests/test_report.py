"""The PDF report: A4 sheets, outline, tables holding their numbers, determinism, figures."""

import io
import math
import re

import numpy as np
import pypdf
import pytest

from tiltalloc.alloc import simulate
from tiltalloc.alloc.plotting import panel_thrust, thrust_series
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis.saturation import N_CERTIFICATE
from tiltalloc.analysis.verify import certificate_heading
from tiltalloc.cli import main
from tiltalloc.reports import analysis3d as A3
from tiltalloc.reports import findings as FND
from tiltalloc.reports import pages as PG
from tiltalloc.reports import report as R
from tiltalloc.reports import tasks as RT
from tiltalloc.reports import typeset as TS
from tiltalloc.reports import vehicle3d as V3

# the module-scoped fixture `quick_pair` is computed once per xdist worker: the module's tests
# run on one worker (conftest turns -n's scheduling into --dist loadgroup)
pytestmark = pytest.mark.xdist_group("test_report")

EPOCH = "1700000000"  # 2023-11-14 22:13:20 UTC
A4 = (595.28, 841.89)  # points


@pytest.fixture(scope="module")
def quick_pair(tmp_path_factory):
    """The quick report built twice with the same SOURCE_DATE_EPOCH: API, then the CLI."""
    mp = pytest.MonkeyPatch()
    mp.setenv("SOURCE_DATE_EPOCH", EPOCH)
    # another engineer may commit between the two builds: pin the provenance line
    mp.setattr(R, "git_describe", lambda: "0123456789ab")
    d = tmp_path_factory.mktemp("report")
    a, b = d / "a.pdf", d / "b.pdf"
    info = R.build_report(a, quick=True)
    rc = main(["report", "--out", str(b), "--quick"])
    mp.undo()
    return info, a, b, rc


@pytest.fixture(scope="module")
def page_texts(quick_pair):
    """The text of each page of the API-built PDF, extracted once (pypdf takes ~5 s of CPU
    over the 22 pages; four tests read it)."""
    return [p.extract_text() for p in pypdf.PdfReader(quick_pair[1]).pages]


def _outline(reader):
    """Top-level outline titles and, per entry, the titles under it."""
    top, children = [], {}
    last = None
    for item in reader.outline:
        if isinstance(item, list):
            children[last] = [x.title for x in item if not isinstance(x, list)]
        else:
            last = item.title
            top.append(last)
    return top, children


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_every_page_is_a4_and_the_outline_has_one_entry_per_section(quick_pair):
    info, a, _, rc = quick_pair
    assert rc == 0 and a.is_file()
    reader = pypdf.PdfReader(a)
    assert len(reader.pages) == info.n_sheets == R.count_pdf_pages(a) > 10
    for i, page in enumerate(reader.pages):
        size = sorted((float(page.mediabox.width), float(page.mediabox.height)))
        assert size == pytest.approx(A4, abs=0.5), (i, size)
    # landscape sheets exist (the experiment pages) and portrait ones (tables, text)
    orient = {float(p.mediabox.width) > float(p.mediabox.height) for p in reader.pages}
    assert orient == {True, False}
    top, children = _outline(reader)
    sections = [s.title for s in PG.SECTIONS if s.title in info.sections]
    assert info.sections == sections
    assert [re.sub(r"^\d+\s+", "", t) for t in top] == sections
    assert [t.split()[0] for t in top] == [str(i + 1) for i in range(len(sections))]
    assert "Sweeps" in info.sections  # the studies over many runs the report runs
    # each page is an entry under its section
    exp = [e.title for e in R.plan(quick=True)]
    under = [re.sub(r"^[\d.]+\s+", "", t) for t in children[top[sections.index("Experiments")]]]
    assert under == exp
    assert reader.metadata.title == "tiltalloc report"
    assert reader.metadata.creation_date.year == 2023  # from SOURCE_DATE_EPOCH


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_paper_figures_are_named_in_the_captions(page_texts):
    text = " ".join(page_texts)
    text = re.sub(r"\s+", " ", text)
    for fig in ("Fig. 7–10", "Fig. 12–15", "Fig. 20–23", "Fig. 24–25"):
        assert f"Reproduces the paper’s {fig}" in text or f"Reproduces the paper's {fig}" in text
    assert "FL4 over 10 s" in text
    # the 10 s FL4 page does not claim the paper's long-run figures
    i = text.rindex("2.4 FL4 over 10 s")  # the page, not its outline entry
    assert "Reproduces" not in text[i:text.index("Figure", i) + 60]


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_text_is_typeset_maths_and_table_1_lists_every_scenario(page_texts):
    """A reviewer's read: no ASCII maths, no Python values, no pointer to the README; the
    first table is Table 1, every built-in scenario with its keys and their units."""
    from tiltalloc.alloc.scenario import builtin_scenarios

    text = re.sub(r"\s+", " ", " ".join(page_texts))
    for ascii_ in ("s^n", "+-", "omega^2", "delta'", "<=", "None", "False", "True",
                   "README explains", "What tiltalloc analyze prints"):
        assert ascii_ not in text, ascii_
    first = re.search(r"Table (\d+):", text)
    assert first and first.group(1) == "1"
    i = text.index("Table 1:")
    table = text[i:text.index("At their default in every", i)]
    for name in builtin_scenarios():
        assert name in table, name
    for unit in ("kg", "N s²", "rad/s", "kg m²"):
        assert unit in table, unit


def _ulp(cell: str) -> float:
    """Unit in the last place of a printed number: 2.2×10⁻⁷ -> 1e-8, 0.020 -> 0.001."""
    m = cell.replace("\u2212", "-").replace("+", "").split("×10")[0]
    dec = len(m.split(".")[1]) if "." in m else 0
    exp = round(math.log10(abs(TS.parse_number(cell) / float(m)))) if "×10" in cell else 0
    return 10.0 ** (exp - dec)


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
@pytest.mark.parametrize("key", ["fl3-10", "fl4-long"])
def test_table_text_holds_the_numbers_of_its_json(quick_pair, page_texts, key):
    """The table's rows, read back from the PDF's text, are the run's metrics (to_dict, the
    JSON of ``compare --json``) to the printed precision."""
    info = quick_pair[0]
    tab = info.tables[key]
    metrics = {o.metrics.allocator: o.metrics.to_dict() for o in info.outcomes[key]}
    pages = page_texts
    title = next(e.title for e in R.plan(quick=True) if e.key == key)
    text = next(t for t in pages if f"{title}: scenario" in t)
    lines = text.splitlines()
    numeric = [c for c in tab["columns"] if c not in ("verdict", "fallbacks")]
    checked = 0
    for row, cells in zip(tab["rows"], tab["cells"], strict=True):
        name = row["name"]
        line = next(ln for ln in lines if ln.startswith(name + " ")
                    and ln.split()[-1] == metrics[name]["verdict"])
        printed = line[len(name):].split()
        assert printed == cells[1:], (name, printed, cells)
        for col, cell in zip(tab["columns"], printed, strict=True):
            raw = metrics[name][col]
            if col not in numeric:
                assert cell == str(raw)
                continue
            if raw is None:
                assert cell in ("never", "–")
                continue
            val = TS.parse_number(cell)
            assert abs(val - raw) <= 0.51 * _ulp(cell) + 1e-300, (name, col, cell, raw)
            checked += 1
    assert checked >= 3 * len(numeric)


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_analysis_pages_print_what_analyze_prints(quick_pair, page_texts):
    """The real loop's margins, the sampled-data and motor-lag predictions and the
    certificate are on the analysis pages, as numbers of the analysis's own JSON."""
    info = quick_pair[0]
    text = re.sub(r"\s+", " ", " ".join(page_texts))
    lin = next(v for k, v in info.analyses.items() if "FL3" in k and "Linear" in k)["data"]
    rp = lin["real_loop"]["realism_predictions"]
    assert f"{rp['largest_stable_delay_samples']} samples" in text
    assert f"{rp['motor_lag_boundary_s']:.4g} s" in text
    assert "peak sensitivity" in text and "disk margin" in text
    sat = next(v for k, v in info.analyses.items() if "Saturation" in k)["data"]
    assert certificate_heading(sat["certificate"]) in text
    # the quick report verifies on 150 samples, fewer than the definition's 500: preliminary,
    # never CERTIFIED or VERIFIED
    cert = sat["certificate"]
    if cert.get("n_samples", 0) < N_CERTIFICATE and cert["status"] not in ("none", "refuted"):
        assert cert["status"] == "preliminary"
        assert f"preliminary ({cert['n_samples']} samples)" in text
        assert "CERTIFIED (" not in text and "VERIFIED (" not in text


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_tables_have_units_and_no_wall_clock(quick_pair):
    info = quick_pair[0]
    cols = PG.comparison_columns()
    assert not any(c.key in ("alloc_median_us", "alloc_worst_us", "steps_per_second")
                   for c in cols)
    assert all(c.unit for c in cols if c.key not in ("fallbacks", "verdict"))
    assert "speed" not in info.tables  # deterministic build: no measurement at all


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_runs_and_verdicts(quick_pair):
    info = quick_pair[0]
    assert set(info.outcomes) == {"fl3-10", "fl3-long", "gait-10", "fl4-10", "fl4-long",
                                  "fl3-fault", "fl3-real"}
    for key, outs in info.outcomes.items():
        assert len(outs) >= 2
        for o in outs:
            m = o.metrics
            assert not m.error, (key, m.error)
            assert m.verdict in M.VERDICTS
            res = o.result  # the thinned series the page plotted: same run
            assert res["t"][-1] == pytest.approx(m.duration)
            assert res["err"][-1] == pytest.approx(m.final_error)
    by = {k: {o.metrics.allocator: o.metrics for o in v} for k, v in info.outcomes.items()}
    assert by["fl3-long"]["pinv"].verdict == "drifts"
    assert by["fl3-long"]["nullspace"].verdict == "tracks"
    assert by["gait-10"]["pinv"].verdict == "saturates"
    assert by["fl4-long"]["pinv"].verdict == "diverges"
    assert by["fl4-long"]["pinv, clamp"].verdict != "diverges"


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_fl4_thrust_panel_is_zero_after_the_crossing_under_clip(quick_pair):
    """Fig. 25's row plots the thrust the clip plant gives: zero while omega < 0, where
    omega^2 of the controller's omega climbs back."""
    from matplotlib.figure import Figure

    info = quick_pair[0]
    res = next(o.result for o in info.outcomes["fl4-long"] if o.metrics.allocator == "pinv")
    assert res.scenario.get("plant.saturation") == "clip"
    ax = Figure().subplots()
    panel_thrust(ax, res)
    (l1, l2) = ax.lines[:2]
    w = np.stack([res["omega1"], res["omega2"]])
    neg = w < 0
    assert neg.any(), "the pinv run must cross zero for this check"
    for i, line in enumerate((l1, l2)):
        t, F = line.get_data()
        assert np.array_equal(t, res["t"])
        assert np.all(F[neg[i]] == 0.0)
        pos = ~neg[i]
        np.testing.assert_allclose(F[pos], res.scenario.vehicle.k_f * w[i, pos] ** 2)
    # after the crossing the controller's omega^2 grows again: the old panel's illusion
    k = int(np.flatnonzero(neg.any(axis=1))[0])
    j = np.flatnonzero(neg[k])
    assert w[k, j[-1]] ** 2 > 100 * w[k, j[0]] ** 2
    assert ax.lines[k].get_ydata()[j[-1]] == 0.0
    # under clamp, the same function gives K_F omega^2 of the clamped omega
    clamp = next(o.result for o in info.outcomes["fl4-long"]
                 if o.metrics.allocator == "pinv, clamp")
    d = thrust_series(clamp)
    assert d["saturation"] == "clamp" and np.all(d["F2"] >= 0)


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_direction_panel_shows_a_difference(quick_pair):
    """Fig. 15 (end window of the long FL3 run): the mid line of pinv sits visibly off the
    direction to the centre, that of nullspace on it."""
    from tiltalloc.alloc.plotting import direction_series

    info = quick_pair[0]
    by = {o.metrics.allocator: o for o in info.outcomes["fl3-long"]}
    T = by["pinv"].metrics.duration
    off = direction_series(by["pinv"].result, (T - 10, T))["mid"]
    on = direction_series(by["nullspace"].result, (T - 10, T))["mid"]
    assert np.all(np.abs(off) > 0.05) and np.all(np.abs(on) < 0.01)
    assert np.ptp(off) < 0.05  # no wrapping jumps inside the window


def test_direction_panel_wraps_a_whole_turn_and_breaks_the_line_there():
    """FL3 + pinv over 10 s: the vehicle circles the centre while it catches up, so the
    unwrapped angle ended a whole turn (2 pi) from where it began -- read as pointing away."""
    from tiltalloc.alloc.plotting import direction_series, vehicle_to_centre

    res = simulate("fl3", "pinv", duration=10.0)
    d = direction_series(res)
    mid = d["mid"]
    ok = np.isfinite(mid)
    assert np.all((mid[ok] > -np.pi) & (mid[ok] <= np.pi))
    raw = np.unwrap(res.scenario.vehicle.mid_line(res["alpha"]) - vehicle_to_centre(res))
    turns = int(np.round(np.ptp(raw) / (2 * np.pi)))
    # each NaN is a wrap: where the wrapped series jumps, and only there
    gaps = np.flatnonzero(~ok)
    assert gaps.size >= turns
    for g in gaps:
        assert abs(mid[g + 1] - mid[g - 1]) > np.pi
    assert np.array_equal(d["t"][ok], res["t"])


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_findings_are_generated_from_numbers(quick_pair):
    info = quick_pair[0]
    p = next(o.metrics for o in info.outcomes["fl3-long"] if o.metrics.allocator == "pinv")
    text = " ".join(info.findings)
    assert f"{p.final_q1:.0f}" in text and f"{p.final_split:+.3f}" in text
    assert "ω₁²" in text and "±" in text and "omega" not in text
    held = M.RunMetrics(**{**p.__dict__, "final_split": 0.0, "verdict": "tracks"})
    again = FND.findings({"fl3-long": [held]})
    assert any("no drift" in s for s in again) and not any("drifted" in s for s in again)


@pytest.mark.slow  # quick_pair: the quick report built twice, 110 s under load
def test_deterministic(quick_pair):
    _, a, b, _ = quick_pair
    assert a.read_bytes() == b.read_bytes()


def test_number_formats():
    assert TS.fmt_sci(2)(2.243e-7) == "2.2×10⁻⁷"
    assert TS.fmt_sci(2)(0.0) == "0"
    assert TS.fmt_sci(3)(9182.4) == "9.18×10³"
    assert TS.fmt_fixed(3, signed=True)(-0.0201) == "\u22120.020"
    assert TS.parse_number("\u22122.2×10⁻⁷") == pytest.approx(-2.2e-7)
    assert TS.parse_number("9.18×10³") == pytest.approx(9180.0)
    assert TS.text("a*b_c #x $y") == r"a\*b\_c \#x \$y"


def _small_plan(monkeypatch, analyses):
    full = PG.plan
    monkeypatch.setattr(PG, "plan", lambda quick=False: full(True)[:1])
    monkeypatch.setattr(PG, "analysis_plan", lambda quick=False: analyses)
    monkeypatch.setattr(PG, "sweep_plan", lambda quick=False: [])
    monkeypatch.setattr(V3, "vehicle3d_plan", lambda quick=False: [])  # no 3-D section
    monkeypatch.setattr(A3, "floquet_plan", lambda quick=False: [])  # nor 3-D analysis
    monkeypatch.setattr(A3, "map_plan", lambda quick=False: [])
    monkeypatch.setattr(A3, "DRIFT_ANGLE_PAGE", False)
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)  # no speed measurement


def _sweep_job(n: int) -> dict:
    return {"n": n, "squares": [i * i for i in range(n)]}


def _sweep_body(data):
    rows = [{"name": str(i), "sq": s} for i, s in enumerate(data.jobs["sweep"]["squares"])]
    src, cells = TS.table([TS.Column("square", "1", "sq", TS.fmt_fixed(0))], rows,
                          first="i", caption="squares")
    data.tables["sweep"] = {"rows": rows, "cells": cells}
    return src


def test_a_registered_page_is_one_function_and_a_failed_analysis_is_a_page(
        monkeypatch, tmp_path):
    _small_plan(monkeypatch, [("Bogus analysis", "tiltalloc.analysis.no_such_module", "f",
                               {})])

    def sweep_pages(cfg):
        return [PG.Page("sweep-demo", "sweeps", "A demo sweep",
                        jobs=[PG.Job("sweep", _sweep_job, (("n", 4),))], body=_sweep_body)]

    monkeypatch.setattr(PG, "PAGE_FACTORIES", [*PG.PAGE_FACTORIES, sweep_pages])
    info = R.build_report(tmp_path / "r.pdf", quick=True, workers=1)
    assert "Bogus analysis (failed)" in info.pages
    assert any("failed" in s and "Bogus" in s for s in info.findings)
    assert info.sections.index("Sweeps") == info.sections.index("Analysis") + 1
    assert info.tables["sweep"]["cells"][-1] == ["3", "9"]
    top, _ = _outline(pypdf.PdfReader(tmp_path / "r.pdf"))
    assert len(top) == len(info.sections)
    text = " ".join(p.extract_text() for p in pypdf.PdfReader(tmp_path / "r.pdf").pages)
    assert "A demo sweep" in text and "no_such_module" in text


def test_cli_prints_one_short_line(monkeypatch, tmp_path, capsys):
    _small_plan(monkeypatch, [])
    assert main(["report", "--out", str(tmp_path / "r.pdf"), "--quick"]) == 0
    out, err = capsys.readouterr()
    assert re.fullmatch(r"wrote \S+r\.pdf \(\d+ pages\) in \d+\.\d s\n", out), out
    assert err == ""  # no bar when stderr is not a terminal


def test_progress_bar_covers_every_task(monkeypatch, tmp_path):
    _small_plan(monkeypatch, [])
    seen = []

    class Bar(R._Progress):
        def __init__(self, enabled):
            self.bar = None
            self.n = 0

        def total(self, n):
            seen.append(("total", n))

        def step(self, what):
            self.n += 1
            seen.append(("step", what))

    monkeypatch.setattr(R, "_Progress", Bar)
    R.build_report(tmp_path / "r.pdf", quick=True, workers=1, progress=True)
    total = seen[0]
    assert total[0] == "total"
    steps = [s for s in seen if s[0] == "step"]
    assert len(steps) == total[1] and steps[-1] == ("step", "typeset")
    assert sum("figure" in s[1] for s in steps) == 1 and len(steps) >= 6


def test_unwritable_output_fails_before_any_simulation(monkeypatch, tmp_path, capsys):
    def boom(*a, **k):
        raise AssertionError("simulated although the output path is bad")

    monkeypatch.setattr(RT, "execute_run", boom)
    assert main(["report", "--out", str(tmp_path / "no" / "dir" / "r.pdf")]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert main(["report", "--out", str(tmp_path)]) == 2  # a directory
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    assert main(["report", "--out", str(tmp_path / "r.pdf")]) == 2
    assert "SOURCE_DATE_EPOCH" in capsys.readouterr().err


def test_interrupt_leaves_no_half_written_pdf(monkeypatch, tmp_path):
    _small_plan(monkeypatch, [])
    target = tmp_path / "r.pdf"
    target.write_bytes(b"previous report")

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(R.TS, "compile_pdf", interrupted)  # after every run and figure
    assert main(["report", "--out", str(target), "--quick"]) == 130
    assert target.read_bytes() == b"previous report"
    assert [p.name for p in tmp_path.iterdir()] == ["r.pdf"]  # no temporary file left
    target.unlink()
    with pytest.raises(KeyboardInterrupt):
        R.build_report(target, quick=True, workers=1)
    assert not target.exists() and not any(tmp_path.iterdir())


def test_count_pdf_pages(tmp_path):
    w = pypdf.PdfWriter()
    for _ in range(3):
        w.add_blank_page(*A4)
    buf = io.BytesIO()
    w.write(buf)
    p = tmp_path / "x.pdf"
    p.write_bytes(buf.getvalue())
    assert R.count_pdf_pages(p) == 3


def test_summary_rows_read_the_analyze_layout():
    lines = ["  designed poles     -1, -1, -1",
             "  drift rate at start delta' = +0.00046 rad/s; drifts",  # label fills its column
             "  beyond it          along 16 directions;",
             "                     no direction diverged",              # continues the row
             "", "saturation"]
    assert TS.summary_rows(lines) == [
        ("designed poles", "-1, -1, -1"),
        ("drift rate at start", "delta' = +0.00046 rad/s; drifts"),
        ("beyond it", "along 16 directions; no direction diverged"),
        ("", "saturation")]
