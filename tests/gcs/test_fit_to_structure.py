"""gcs.flight.fit_to_structure: an estimate cut to the planner's compiled structure."""

from __future__ import annotations

import pytest

from gcs.flight import MOTION_STRUCTURE, fit_to_structure
from planner.scenario import PLATFORM_DOFS, PlatformMotion, SineTerm


def test_keeps_the_largest_terms_of_each_dof_and_pads_the_rest_with_zero_terms():
    heave = (SineTerm(0.01, 3.0, 0.1), SineTerm(-0.2, 0.8, 0.2), SineTerm(0.05, 1.6, 0.3))
    roll = (SineTerm(0.1, 2.5, 0.0),)
    m = PlatformMotion(position_m=(1.0, 2.0, 0.3), euler_rad=(0.0, 0.0, 0.0), heave=heave, roll=roll)
    out = fit_to_structure(m)
    assert tuple(len(out.terms(d)) for d in PLATFORM_DOFS) == MOTION_STRUCTURE
    assert out.terms("heave") == (heave[1], heave[2])          # by |amplitude|, the smallest dropped
    assert out.terms("roll") == (roll[0], SineTerm(0.0, 1.0, 0.0))
    assert out.terms("surge") == (SineTerm(0.0, 1.0, 0.0),)
    assert out.position_m == m.position_m and out.euler_rad == m.euler_rad
    # a structure of the wrong length is refused
    with pytest.raises(ValueError, match="expected 6 counts"):
        fit_to_structure(m, (1, 1))
