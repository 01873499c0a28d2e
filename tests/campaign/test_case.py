"""The pure parts of a case: the deck's vertical velocity at a touchdown time, and a row's keys."""

from __future__ import annotations

import math

import pytest

from campaign.case import CaseResult, deck_vertical_velocity_mps
from campaign.spec import campaign_from_dict, case_spec


def _case(phase: float):
    spec = campaign_from_dict({"name": "t", "scenarios": ["lab-deck"], "count": 1, "seed": 1,
                               "vary": {"deck_phase": phase}})
    return case_spec(spec, 0)


def test_deck_vertical_velocity_is_the_shifted_heave_rate():
    # lab-deck: heave 0.10 sin(pi t) m, the deck's period 10 s; phase 0.25 shifts the clock by 2.5 s,
    # so vz(t) = 0.10 pi cos(pi (t + 2.5))
    c = _case(0.25)
    assert c.inputs.deck_shift_s == pytest.approx(2.5, abs=1e-6)
    assert deck_vertical_velocity_mps(c, 0.5) == pytest.approx(-0.1 * math.pi, abs=1e-5)
    assert deck_vertical_velocity_mps(c, 0.0) == pytest.approx(0.0, abs=1e-5)
    assert deck_vertical_velocity_mps(_case(0.0), 0.0) == pytest.approx(0.1 * math.pi, abs=1e-5)
    assert deck_vertical_velocity_mps(_case(0.0), 1.0) == pytest.approx(-0.1 * math.pi, abs=1e-5)


def test_a_row_carries_the_deck_vertical_velocity_after_the_errors_and_before_the_inputs():
    c = _case(0.1)
    row = CaseResult(c.inputs, "landed", "", "", "deck", 0.01, -0.1, 1.0, 0.25, 3.0, 3.1, 0.5, 0.1, 1.0, 5.1, 0.02).row()
    keys = list(row)
    assert row["touchdown_deck_vertical_velocity_mps"] == 0.25 and row["case"] == 0
    assert keys.index("touchdown_attitude_error_deg") < keys.index("touchdown_deck_vertical_velocity_mps") \
        < keys.index("time_to_land_s") < keys.index("scenario")
