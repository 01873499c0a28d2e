"""Test-only: case rows without planning or flying, a pure function of the case (for the engine's
``task=`` hook and for the report's tests)."""

from __future__ import annotations

import numpy as np

from campaign.case import CaseResult, case_scenario, deck_vertical_velocity_mps, downsample_trajectory, judge
from campaign.spec import CaseSpec, campaign_from_dict, case_spec

SPEC = {"name": "fake", "scenarios": ["lab-deck"], "count": 12, "seed": 3,
        "vary": {"deck_phase": {"uniform": [0.0, 1.0]}, "mass_scale": {"uniform": [0.9, 1.1]}}}


def fake_task(case: CaseSpec) -> dict:
    """Every fifth case (index 4, 9, ..) has no plan; the others touch the deck 3 s into the plan with
    errors that grow with the index and the deck phase."""
    i = case.inputs
    if i.index % 5 == 4:
        return CaseResult(i, "plan_not_solved", "Maximum_Iterations_Exceeded", "IPOPT after 1.0 s", None, None, None,
                          None, None, None, None, 1.0, 0.5, 0.0, 0.0, None).row()
    pos, spd, att = 0.005 + 0.01 * (i.index % 4), -0.05 - 0.04 * (i.index % 3), 0.5 + 4.0 * i.deck_phase
    outcome, reason, detail = judge("deck", pos, spd, att)
    return CaseResult(i, outcome, reason, detail, "deck", pos, spd, att, deck_vertical_velocity_mps(case, 3.0), 3.0, 3.1,
                      1.0, 0.5, 0.2, 5.0, 0.01, trajectory=fake_trajectory(case, pos)).record()


def fake_trajectory(case: CaseSpec, position_error_m: float):
    """A straight flight at 100 Hz from 1 m above the start's deck point (hover from -2 s) to ``position_error_m``
    beside the deck centre at t = 3 s (the plan: onto the centre)."""
    from planner.platform import platform_state
    platform = case_scenario(case).platform
    t = np.round(np.arange(-200, 300) * 0.01, 9)
    deck = np.array([platform_state(platform, x).position_m for x in t])
    s = np.clip(t / 3.0, 0.0, 1.0)[:, None]
    start = deck[0] + np.array([-1.5, 0.0, 1.0])
    ref = (1.0 - s) * start + s * deck
    veh = ref + s * np.array([position_error_m, 0.0, 0.0])
    end = platform_state(platform, 3.0).position_m + np.array([position_error_m, 0.0, 0.0])
    return downsample_trajectory(t, veh, ref, platform, 3.0, end, True)


def fake_rows(count: int = 12) -> list[dict]:
    spec = campaign_from_dict(SPEC)
    return [fake_task(case_spec(spec, k)) for k in range(count)]
