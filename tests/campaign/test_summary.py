"""The pure parts of a case's record and of the summary: the aims and the Wilson interval."""

from __future__ import annotations

import math

import pytest

from campaign.case import judge
from campaign.summary import aim_ratio, binned_success, summarize, summary_table, wilson_interval, worst_cases


def test_judge_against_the_aims():
    assert judge("deck", 0.01, -0.08, 1.0) == ("landed", "", "")
    assert judge("deck", 0.04, -0.2, 1.0)[:2] == ("outside_aims", "position+speed")
    assert judge("deck", 0.01, -0.08, 3.5) == ("outside_aims", "attitude", "attitude 3.5 deg")
    assert judge(None, None, None, None)[0] == "no_touchdown"
    assert judge("ground", 0.5, -1.0, 10.0)[0] == "missed_deck"


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0 and wilson_interval(0, 0) == (0.0, 1.0)
    # exact at the edges for every n (4 of 4 was 1 - 1e-16 before, which made matplotlib refuse a bar's error bar)
    assert all(wilson_interval(n, n)[1] == 1.0 and wilson_interval(0, n)[0] == 0.0 for n in range(1, 200))


def test_summary_counts_each_case_once_and_groups_failures():
    def row(i, outcome, reason="", pos=0.01, sc="a"):
        return {"case": i, "scenario": sc, "outcome": outcome, "reason": reason, "touchdown_position_error_m": pos,
                "touchdown_relative_velocity_mps": -0.1, "touchdown_attitude_error_deg": 1.0}
    rows = [row(0, "landed"), row(1, "outside_aims", "attitude"), row(1, "outside_aims", "attitude"),
            row(2, "plan_not_solved", "Maximum_CpuTime_Exceeded", None, "b"), row(3, "landed", pos=0.02, sc="b")]
    s = summarize(rows, "x", ran=2)
    assert s["cases"] == 4 and s["landed"] == 2 and s["success_rate"] == 0.5 and s["ran"] == 2
    assert s["failures"] == {"outside_aims": 1, "plan_not_solved": 1}
    assert s["failure_reasons"] == {"outside_aims: attitude": 1, "plan_not_solved: Maximum_CpuTime_Exceeded": 1}
    assert s["touchdown_errors"]["touchdown_position_error_m"]["n"] == 3
    assert s["touchdown_errors"]["touchdown_relative_velocity_mps"]["median"] == pytest.approx(0.1)
    assert s["by_scenario"]["b"]["cases"] == 2 and s["by_scenario"]["b"]["landed"] == 1


def _row(i, outcome, phase, pos=0.01, spd=-0.1, att=1.0, sc="a"):
    return {"case": i, "scenario": sc, "outcome": outcome, "reason": "", "deck_phase": phase,
            "touchdown_position_error_m": pos, "touchdown_relative_velocity_mps": spd, "touchdown_attitude_error_deg": att}


def test_summary_has_the_maximum_of_each_touchdown_error():
    rows = [_row(0, "landed", 0.1, pos=0.01), _row(1, "landed", 0.2, pos=0.02, spd=-0.3), _row(2, "landed", 0.3, pos=0.05),
            _row(3, "no_touchdown", 0.4, None, None, None)]
    e = summarize(rows)["touchdown_errors"]
    assert e["touchdown_position_error_m"] == {"median": 0.02, "p95": pytest.approx(0.047), "max": 0.05, "n": 3}
    assert e["touchdown_relative_velocity_mps"]["max"] == pytest.approx(0.3)


def test_binned_success_against_hand_counts():
    # phases 0.05, 0.1, 0.2 (landed, landed, failed) in [0, 0.25); none in [0.25, 0.5); 0.5 landed and
    # 1.0 failed in [0.5, 1] (the last bin closed); case 1 seen twice counts its last row (failed);
    # a row without a phase is left out
    rows = [_row(0, "landed", 0.05), _row(1, "landed", 0.1), _row(1, "outside_aims", 0.1), _row(2, "landed", 0.12),
            _row(3, "outside_aims", 0.2), _row(4, "landed", 0.5), _row(5, "missed_deck", 1.0), _row(6, "landed", None)]
    bins = binned_success(rows, "deck_phase", [0.0, 0.25, 0.5, 1.0])
    assert [(b.lo, b.hi, b.cases, b.landed) for b in bins] == [(0.0, 0.25, 4, 2), (0.25, 0.5, 0, 0), (0.5, 1.0, 2, 1)]
    assert bins[0].success_rate == 0.5 and bins[1].success_rate is None and bins[2].success_rate == 0.5
    assert bins[0].wilson95 == wilson_interval(2, 4) and bins[1].wilson95 == (0.0, 1.0)
    assert bins[0].wilson95[0] == pytest.approx(0.1500, abs=1e-3) and bins[0].wilson95[1] == pytest.approx(0.8500, abs=1e-3)


def test_aim_ratio_and_worst_cases_rank_no_touchdown_first_then_the_largest_ratio():
    rows = [_row(0, "landed", 0.1, pos=0.015, spd=-0.03, att=0.3),      # 0.5 (position)
            _row(1, "outside_aims", 0.2, pos=0.01, spd=-0.06, att=6.0),  # 2.0 (attitude)
            _row(2, "outside_aims", 0.3, pos=0.01, spd=-0.3, att=1.0),   # 2.0 (speed)
            _row(3, "plan_not_solved", 0.4, None, None, None),
            _row(4, "outside_aims", 0.5, pos=0.09, spd=0.0, att=0.0)]    # 3.0 (position)
    assert aim_ratio(rows[0]) == pytest.approx(0.5) and aim_ratio(rows[2]) == pytest.approx(2.0)
    assert aim_ratio(rows[3]) == math.inf
    assert [r["case"] for r in worst_cases(rows, 4)] == [3, 4, 1, 2]
    assert [r["case"] for r in worst_cases(rows, 10)] == [3, 4, 1, 2, 0] and worst_cases(rows, 0) == []


def test_summary_table_cells():
    rows = [_row(0, "landed", 0.1, pos=0.01), _row(1, "outside_aims", 0.2, pos=0.02, sc="b"),
            _row(2, "landed", 0.3, pos=0.03, sc="b")]
    groups, table = summary_table(summarize(rows, "x"))
    assert groups == ["a", "b", "all"]
    cells = dict(table)
    assert cells["cases"] == ["1", "2", "3"] and cells["within the aims"] == ["1", "1", "2"]
    lo, hi = wilson_interval(2, 3)
    assert cells["share (Wilson 95 %)"][2] == f"67 % ({100 * lo:.0f}-{100 * hi:.0f})"
    assert cells["position error cm, median / p95 / max"][1] == "2.50 / 2.95 / 3.00"


def test_summary_has_the_estimates_median_its_failures_and_the_deck_prediction_error():
    def row(i, fitted, est_s, pred_m, outcome="landed"):
        return {"case": i, "scenario": "a", "outcome": outcome, "reason": "", "estimate_fitted": fitted,
                "estimate_time_s": est_s, "deck_prediction_error_m": pred_m}
    rows = [row(0, True, 0.1, 1e-4) | {"replans": 2, "replans_late": 1}, row(1, True, 0.3, 3e-4) | {"replans": 3},
            row(2, True, 0.2, 2e-4),
            row(3, False, 0.05, None, "no_deck_estimate"), {"case": 4, "scenario": "a", "outcome": "landed"}]
    s = summarize(rows)
    # the failed fit's time and the row of an older version (no estimate) are left out of the median
    assert s["estimate_time_s_median"] == pytest.approx(0.2) and s["estimate_failures"] == 1
    assert s["deck_prediction_error_m_median"] == pytest.approx(2e-4) and s["deck_prediction_error_m_max"] == 3e-4
    assert s["failures"]["no_deck_estimate"] == 1 and s["replans"] == 5 and s["replans_late"] == 1
    assert summarize(rows[4:])["estimate_time_s_median"] is None
