"""The campaign's results as one table (results.parquet, results.csv): one row per case, sorted by
case, the columns in a fixed order. Pure: rows in (the dicts of results.jsonl), columns out.

Column order: :data:`FIRST` (the case, its outcome and the three touchdown errors), then the rest of
the case's record (:data:`OUTCOME`), its deck estimate and replans (:data:`ESTIMATE`), its inputs
(campaign.spec.CaseInputs, in their order), its timings (:data:`TIMINGS`), then any other key a
row has, sorted (a row of another version). A record's trajectory (campaign.case.TRAJECTORY_KEY) is
not a column: it stays in results.jsonl.
"""

from __future__ import annotations

from dataclasses import fields

from campaign.case import TRAJECTORY_KEY
from campaign.spec import CaseInputs
from campaign.summary import one_row_per_case

FIRST = ("case", "outcome", "touchdown_position_error_m", "touchdown_relative_velocity_mps",
         "touchdown_attitude_error_deg")
OUTCOME = ("reason", "detail", "touchdown_surface", "touchdown_deck_vertical_velocity_mps", "time_to_land_s",
           "planned_t_f_s", "rms_tracking_error_m")
ESTIMATE = ("estimate_fitted", "estimate_reason", "estimate_window_s", "estimate_samples", "deck_prediction_error_m",
            "deck_prediction_vertical_velocity_error_mps", "replans", "replans_asked", "replans_late", "replans_failed")
INPUTS = tuple(f.name for f in fields(CaseInputs) if f.name != "index")
TIMINGS = ("solve_time_s", "solve_wall_s", "build_time_s", "estimate_time_s", "replan_time_s", "fly_time_s",
           "simulated_s",
           "fly_x_real_time")
KNOWN = FIRST + OUTCOME + ESTIMATE + INPUTS + TIMINGS


def result_columns(rows: list[dict]) -> list[str]:
    """Every known column (a row without one has it empty), then the rows' other keys, sorted."""
    extra = sorted({k for r in rows for k in r} - set(KNOWN) - {TRAJECTORY_KEY})
    return list(KNOWN) + extra


def result_table(rows: list[dict]) -> tuple[list[str], list[list]]:
    """(columns, one list of values per case sorted by case, None where a row has no value)."""
    rows = one_row_per_case(rows)
    cols = result_columns(rows)
    return cols, [[r.get(c) for c in cols] for r in rows]
