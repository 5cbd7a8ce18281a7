"""The PDF report: pages present, tables filled from results, determinism, bad paths."""

import re

import pytest

from tiltalloc.analysis import metrics as M
from tiltalloc.cli import main
from tiltalloc.reports import findings as FND
from tiltalloc.reports import report as R

EPOCH = "1700000000"  # 2023-11-14 22:13:20 UTC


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


def test_pages_present(quick_pair):
    info, a, _, rc = quick_pair
    assert rc == 0 and a.is_file()
    exps = R.plan(quick=True)
    ana = R.analysis_plan(quick=True)
    assert len(info.pages) == 1 + 2 * len(exps) + len(ana) + 1 == 17
    assert R.count_pdf_pages(a) == len(info.pages)
    assert info.pages[0] == "What was run" and info.pages[-1] == "Findings"
    assert info.pages[1:1 + len(exps)] == [e.title for e in exps]
    assert info.pages[1 + len(exps):1 + 2 * len(exps)] == [f"Comparison: {e.title}"
                                                           for e in exps]
    for (title, *_), page in zip(ana, info.pages[1 + 2 * len(exps):-1], strict=True):
        assert page in (title, title + " (failed)")
    titles = " ".join(info.pages)
    for fig in ("Fig. 7-10", "Fig. 12-15", "Fig. 20-23", "Fig. 24-25"):
        assert fig in titles
    raw = a.read_bytes()
    assert b"/Title (tiltalloc report)" in raw
    assert b"D:20231114221320" in raw  # CreationDate from SOURCE_DATE_EPOCH


def test_tables_filled_from_results(quick_pair):
    info = quick_pair[0]
    assert set(info.outcomes) == {"fl3-10", "fl3-long", "gait-10", "fl4-10", "fl4-long"}
    for key, outs in info.outcomes.items():
        assert len(outs) >= 2
        for o in outs:
            m = o.metrics
            assert not m.error, (key, m.error)
            assert m.verdict in M.VERDICTS
            res = o.result  # the thinned series the page plotted: same run
            assert res["t"][-1] == pytest.approx(m.duration)
            assert res["err"][-1] == pytest.approx(m.final_error)
            assert res["split"][-1] == pytest.approx(m.final_split)
    by = {k: {o.metrics.allocator: o.metrics for o in v} for k, v in info.outcomes.items()}
    # the paper's phenomena, read from the measured rows
    assert by["fl3-long"]["pinv"].verdict == "drifts"
    assert by["fl3-long"]["nullspace"].verdict == "tracks"
    assert by["gait-10"]["pinv"].verdict == "saturates"
    assert by["fl4-long"]["pinv"].verdict == "diverges"
    assert by["fl4-long"]["pinv, clamp"].verdict != "diverges"
    # deterministic mode: the wall-clock columns are not in the tables
    _, heads, cells = M.table_cells(list(by["fl3-10"].values()), timings=False)
    assert not any("alloc" in h or "steps" in h for h in heads)
    assert all(len(c) == len(heads) for c in cells)


def test_findings_are_generated_from_numbers(quick_pair):
    info = quick_pair[0]
    p = next(o.metrics for o in info.outcomes["fl3-long"] if o.metrics.allocator == "pinv")
    text = " ".join(info.findings)
    assert f"{p.final_q1:.0f}" in text and f"{p.final_split:+.3f}" in text
    # other numbers, other sentences: the wording follows the thresholds
    held = M.RunMetrics(**{**p.__dict__, "final_split": 0.0, "verdict": "tracks"})
    again = FND.findings({"fl3-long": [held]})
    assert any("no drift" in s for s in again) and not any("drifted" in s for s in again)


def test_deterministic(quick_pair):
    _, a, b, _ = quick_pair
    assert a.read_bytes() == b.read_bytes()


def _small_plan(monkeypatch, analyses):
    full = R.plan

    monkeypatch.setattr(R, "plan", lambda quick=False: full(True)[:1])
    monkeypatch.setattr(R, "analysis_plan", lambda quick=False: analyses)


def test_failed_analysis_is_a_page(monkeypatch, tmp_path):
    _small_plan(monkeypatch, [("Bogus analysis", "tiltalloc.analysis.no_such_module", "f", {})])
    info = R.build_report(tmp_path / "r.pdf", quick=True, workers=1)
    assert info.pages[-2] == "Bogus analysis (failed)"
    assert R.count_pdf_pages(tmp_path / "r.pdf") == 5
    assert any("failed" in s and "Bogus" in s for s in info.findings)


def test_unwritable_output_fails_before_any_simulation(monkeypatch, tmp_path, capsys):
    def boom(*a, **k):
        raise AssertionError("simulated although the output path is bad")

    monkeypatch.setattr(R, "run_many", boom)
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

    monkeypatch.setattr(R.F, "table_page", interrupted)  # after the first pages are written
    assert main(["report", "--out", str(target), "--quick"]) == 130
    assert target.read_bytes() == b"previous report"
    assert [p.name for p in tmp_path.iterdir()] == ["r.pdf"]  # no temporary file left
    target.unlink()
    with pytest.raises(KeyboardInterrupt):
        R.build_report(target, quick=True, workers=1)
    assert not target.exists() and not any(tmp_path.iterdir())


def test_count_pdf_pages(tmp_path):
    p = tmp_path / "x.pdf"
    p.write_bytes(b"<< /Type /Pages /Count 2 >> << /Type /Page >> <</Type/Page/Parent 1 0 R>>")
    assert R.count_pdf_pages(p) == 2
    assert re.search(rb"/Type\s*/Page(?![a-zA-Z])", b"/Type /Pages") is None
