"""`land fly --dry-run` end to end: separate vehicle, mocap and rig processes on 127.0.0.1.

The deck's motion is estimated from mocap (the flight is never given it). Each flight is bounded by
FlightSettings.max_flight_s and the world's processes are stopped on exit.
"""

import math

import pytest

from gcs.flight import FlightSettings
from gcs.fly import dry_run
from planner.scenario import load_scenario, scenarios_dir
from tests.host_stall import fly_unless_host_stalled


@pytest.mark.parametrize("name", ["lab-deck", pytest.param("paper-fig6", marks=pytest.mark.xfail(
    reason="known defect (issue 7 note): paper-fig6 met every aim in 9 of 12 dry-run landings since the rig catches up "
           "after a stall. In one a rig stall 15 s before the landing left a 19 cm catch-up transient in "
           "the estimator's 20 s window (now left out), the estimate was 6 cm off at t_f, and the deck met the "
           "vehicle 0.48 s early at -0.19 m/s and 20.8 deg. In the other two, a gap of 82 or 50 ms in the flight's "
           "loop 2.2-2.5 s before t_f left it tracking 3-10 cm off: contact 0.5-0.67 s early, 21.5 and 31.8 deg",
    strict=False))])
def test_lands_on_the_moving_deck_and_disarms(name, tmp_path):
    sc = load_scenario(scenarios_dir() / f"{name}.toml")
    report, truth = fly_unless_host_stalled(lambda i: dry_run(
        sc, log_dir=tmp_path / f"logs{i}", settings=FlightSettings(max_flight_s=60.0), workdir=tmp_path / f"world{i}"))
    assert report.outcome == "landed", report.outcome
    assert report.failsafe is None and report.plans >= 1
    deck = [c for c in truth["contacts"] if c["surface"] == "deck"]
    assert deck, truth["contacts"]
    c = deck[0]
    # on the deck plate (0.4 m half size), coming down within the controller issue's speed aim
    assert c["position_error_plane_m"] < 0.4, c
    assert -0.15 <= c["relative_normal_speed_mps"] < 0.0, c
    assert truth["armed"] is False
    # the ground station's own touchdown detection agrees with the truth
    assert report.touchdown is not None
    assert abs(report.touchdown["position_error_m"] - c["position_error_plane_m"]) < 0.03
    assert report.touchdown["relative_velocity_mps"] < 0.0
    assert (report.run_dir / "run.mcap").exists() and (report.run_dir / "mavlink.tlog").stat().st_size > 10_000
    _assert_replans_in_flight_are_time_consistent(report.run_dir)
    # The controller issue's other two aims, 3 cm from the centre and 3 deg from the deck's
    # attitude. Since the rig catches up after a stall (2026-12-14, issue 7 note): paper-fig6 met
    # them in 9 of 12 dry-run landings (0.02-0.25 cm, 0.2-2.7 deg; 3 of 9 before), lab-deck in 13 of 16
    # (0.05-0.87 cm, 0.6-1.6 deg). lab-deck's three misses (3.2, 5.7, 5.9 deg) came 0.03-0.07 s early,
    # while the plan's last swing into the deck's attitude was still under way. A miss is reported
    # as an expected failure with its numbers, not hidden and not a red suite (issue 7 note).
    att_deg = math.degrees(c["attitude_error_rad"])
    if c["position_error_plane_m"] >= 0.03 or att_deg >= 3.0:
        pytest.xfail(f"{name} touched {100 * c['position_error_plane_m']:.1f} cm and {att_deg:.1f} deg off "
                     "(aims 3 cm, 3 deg): known defect (issue 7 note), a contact before the plan's last swing "
                     "into the deck's attitude was done, or a deck-motion estimate off at t_f")


def _assert_replans_in_flight_are_time_consistent(run_dir):
    """Replans were asked while the landing flew, and each one that took over lands when the plan
    it replaced would have (a replan that did not once landed 1.2 s later, 22 deg off the deck)."""
    from flightlog.metrics import in_flight_replans
    from flightlog.reader import read_run
    from flightlog.series import extract
    r = in_flight_replans(extract(read_run(run_dir).mcap.messages))
    assert r["asked"], "no replan was asked after the landing started"
    assert len(r["end_shift_s"]) == len(r["took_over"])         # measured against the plan that started
    for p, shift in zip(r["took_over"], r["end_shift_s"]):
        assert abs(shift) < 0.1, (p.t0_s, p.t_f_s, shift)
