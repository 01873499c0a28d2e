"""The pure parts of a case's record and of the summary: the aims and the Wilson interval."""

from __future__ import annotations

import pytest

from campaign.case import judge
from campaign.summary import summarize, wilson_interval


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
