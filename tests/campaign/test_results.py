"""The results table's columns and rows: fixed order, one row per case sorted by case."""

from __future__ import annotations

from campaign.results import FIRST, INPUTS, TIMINGS, result_columns, result_table
from tests.campaign.fake_cases import fake_rows


def test_columns_start_with_the_case_outcome_and_errors_then_inputs_then_timings():
    cols = result_columns(fake_rows(3))
    assert cols[:5] == ["case", "outcome", "touchdown_position_error_m", "touchdown_relative_velocity_mps",
                        "touchdown_attitude_error_deg"] == list(FIRST)
    assert cols.index("touchdown_deck_vertical_velocity_mps") < cols.index("scenario") == cols.index(INPUTS[0])
    assert cols.index(INPUTS[-1]) < cols.index(TIMINGS[0]) and cols[-len(TIMINGS):] == list(TIMINGS)
    # every key of a record is a column but its trajectory (kept in results.jsonl only)
    record = fake_rows(1)[0]
    assert "trajectory" in record and "trajectory" not in cols
    assert set(cols) == set(record) - {"trajectory"} and len(cols) == len(set(cols))


def test_table_has_one_row_per_case_sorted_the_last_row_of_a_case_kept_and_missing_values_none():
    rows = fake_rows(4)
    later = dict(rows[1], outcome="error", new_key=7)
    error_row = {"case": 9, "outcome": "error", "reason": "ValueError", "detail": "x", "scenario": "lab-deck"}
    cols, values = result_table([rows[3], rows[1], error_row, rows[0], later, rows[2]])
    assert cols[-1] == "new_key"
    assert [v[0] for v in values] == [0, 1, 2, 3, 9]
    by = {v[0]: dict(zip(cols, v)) for v in values}
    assert by[1]["outcome"] == "error" and by[1]["new_key"] == 7 and by[0]["new_key"] is None
    assert by[9]["touchdown_position_error_m"] is None and by[9]["solve_time_s"] is None
    assert by[2]["mass_scale"] == rows[2]["mass_scale"]
