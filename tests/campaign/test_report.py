"""The files beside results.jsonl: results.parquet and results.csv agree with the rows, the plots are
PNGs, report.html is self-contained and shows the summary's numbers."""

from __future__ import annotations

import base64
import csv
import re

import pyarrow.parquet as pq
import pytest

from campaign.report import PLOTS, report_html, write_outputs, write_plots, write_tables
from campaign.results import result_columns
from campaign.summary import one_row_per_case, summarize, summary_table
from tests.campaign.fake_cases import fake_rows

PNG = b"\x89PNG\r\n\x1a\n"


def _csv_value(text: str, like):
    """A csv cell read back as the type of the value it was written from ("" for None or "")."""
    return text if like is None or isinstance(like, str) else type(like)(text)


def test_parquet_and_csv_agree_row_by_row_with_the_rows(tmp_path):
    rows = fake_rows(12)
    shuffled = rows[5:] + rows[:5] + [rows[2]]      # out of order and case 2 twice
    parquet, csv_path = write_tables(shuffled, tmp_path)
    cols = result_columns(rows)
    table = pq.read_table(parquet)
    assert table.column_names == cols and table.num_rows == 12
    back = table.to_pylist()
    with open(csv_path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        lines = list(reader)
    assert header == cols and len(lines) == 12
    for want, got_pq, got_csv in zip(rows, back, lines):       # rows are in case order 0..11
        assert got_pq == {c: want.get(c) for c in cols}
        assert [_csv_value(t, want.get(c)) for t, c in zip(got_csv, cols)] == [
            "" if want.get(c) is None else want.get(c) for c in cols]
    assert [r["case"] for r in back] == list(range(12))
    assert back[4]["touchdown_position_error_m"] is None and lines[4][cols.index("touchdown_position_error_m")] == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv", "results.parquet"]    # no temp files left


def test_plots_are_pngs_and_a_plot_with_nothing_to_draw_is_removed(tmp_path):
    rows = fake_rows(12)
    paths = write_plots(rows, tmp_path)
    assert [p.stem for p in paths] == list(PLOTS)
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000
    # only cases without a plan: nothing touched down, so only the deck-phase plot is left
    paths = write_plots([r for r in rows if r["outcome"] == "plan_not_solved"], tmp_path)
    assert [p.stem for p in paths] == ["success_by_deck_phase"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["success_by_deck_phase.png"]


def test_report_is_self_contained_with_the_summary_numbers_and_png_images(tmp_path):
    rows = fake_rows(12)
    s = summarize(rows, "fake", ran=12)
    paths = write_outputs(rows, s, tmp_path)
    assert {p.name for p in paths} == {"results.parquet", "results.csv", "report.html"} | {f"{n}.png" for n in PLOTS}
    doc = (tmp_path / "report.html").read_text(encoding="utf-8")
    # the numbers: 12 cases; 3 without a plan (4, 9) and the landed count as the summary has it
    assert s["cases"] == 12 and s["failures"]["plan_not_solved"] == 2
    assert f"12 cases, {s['landed']} within the aims" in doc
    for label, cells in summary_table(s)[1]:
        assert label in doc and all(c in doc for c in cells)
    for reason, n in s["failure_reasons"].items():
        assert f"<li>{n} x {reason}</li>" in doc
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', doc)
    assert len(images) == len(PLOTS)
    assert all(base64.b64decode(x, validate=True).startswith(PNG) for x in images)
    assert (base64.b64decode(images[0]) == (tmp_path / "touchdown_errors.png").read_bytes())
    # no network: every src is inline, every href a file beside it
    assert re.findall(r'src="(?!data:)', doc) == [] and "http" not in doc.lower()
    # one line per worst case, worst first: the two without a plan, by case
    worst = re.findall(r'<tr id="case-(\d+)">', doc)
    assert worst[:2] == ["4", "9"] and len(worst) == 10 and len(set(worst)) == 10


def test_report_html_escapes_text():
    rows = [dict(r, scenario="<b>&") for r in fake_rows(3)]
    doc = report_html(summarize(rows, "<x>"), rows, {})
    assert "<b>&" not in doc and "&lt;b&gt;&amp;" in doc and "Campaign &lt;x&gt;" in doc


@pytest.mark.parametrize("count", [1, 5])
def test_outputs_for_few_cases(tmp_path, count):
    rows = fake_rows(count)
    write_outputs(rows, summarize(rows, "fake"), tmp_path)
    assert pq.read_table(tmp_path / "results.parquet").num_rows == len(one_row_per_case(rows))
    assert (tmp_path / "report.html").stat().st_size > 0


def test_bins_all_within_or_all_outside_the_aims_plot(tmp_path):
    # 4 of 4 landed: the Wilson interval's top must not fall below the rate (a negative error bar)
    rows = [dict(r, outcome="landed", deck_phase=0.1 + 0.01 * r["case"]) for r in fake_rows(4)]
    rows += [dict(r, case=r["case"] + 4, outcome="outside_aims", deck_phase=0.9) for r in fake_rows(4)]
    assert [p.stem for p in write_plots(rows, tmp_path)] == list(PLOTS)


def test_the_worst_trajectories_plot_draws_the_worst_cases_that_flew_in_their_order():
    from campaign.report import WORST_DRAWN, plot_worst_trajectories
    from campaign.summary import worst_cases
    rows = fake_rows(12)
    fig = plot_worst_trajectories(rows)
    flown = [r for r in rows if "trajectory" in r]
    want = [f"case {r['case']} " for r in worst_cases(flown, WORST_DRAWN)]
    titles = [ax.get_title() for ax in fig.axes[::2]]
    assert len(fig.axes) == 2 * WORST_DRAWN and [t[:len(w)] for t, w in zip(titles, want)] == want
    # the cases without a plan (4, 9) rank first among all, but have nothing to draw
    assert [r["case"] for r in worst_cases(rows, 2)] == [4, 9] and not any(t.startswith(("case 4 ", "case 9 ")) for t in titles)
    # the side view of the worst: the vehicle ends its recorded position error beside the deck centre, on it
    x, z = fig.axes[0].lines[0].get_data()
    worst = worst_cases(flown, 1)[0]
    assert x[-1] == pytest.approx(worst["touchdown_position_error_m"], abs=1e-4) and z[-1] == pytest.approx(0.0, abs=1e-4)
    # rows without trajectories (another version's): no plot
    assert plot_worst_trajectories([{k: v for k, v in r.items() if k != "trajectory"} for r in rows]) is None


def test_the_report_shows_each_spot_check_beside_the_closed_loop_and_counts_agreement():
    rows = fake_rows(3)
    s = summarize(rows, "fake")
    s["spot_checks"] = [
        {"case": 0, "closed_loop_outcome": "landed", "closed_loop_touchdown_position_error_m": 0.012,
         "dry_run_outcome": "landed", "dry_run_flight_outcome": "landed", "dry_run_touchdown_position_error_m": 0.021,
         "dry_run_run_dir": "out/spot-checks/<run0>"},
        {"case": 1, "closed_loop_outcome": "landed", "dry_run_outcome": "error", "dry_run_flight_outcome": "error"}]
    doc = report_html(s, rows, {})
    assert "Spot checks: full dry runs" in doc and "the same as the closed loop's in 1 of 2" in doc
    assert "1.20 / 2.10" in doc and "out/spot-checks/&lt;run0&gt;" in doc and "- / -" in doc
    s["spot_checks"] = []
    assert "Spot checks" not in report_html(s, rows, {})
