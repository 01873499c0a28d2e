"""gcs.preflight: the parameter rules (pure) and run_preflight against the software vehicle over UDP."""

from __future__ import annotations

import pytest

from gcs.preflight import check_vehicle_params, run_preflight
from sim.mavlink_vehicle import EndpointConfig
from tests.gcs.test_link import FAST, running_vehicle


def test_px4_good_params_pass():
    assert check_vehicle_params("px4", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4}) == []
    assert check_vehicle_params("px4", {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5.0, "COM_OBL_ACT": 1}) == []


@pytest.mark.parametrize("params, name, found", [
    ({"COM_OF_LOSS_T": 5.0, "COM_OBL_RC_ACT": 4}, "COM_OF_LOSS_T", "found 5 s"),
    ({"COM_OF_LOSS_T": float("nan"), "COM_OBL_RC_ACT": 4}, "COM_OF_LOSS_T", "found nan"),
    ({"COM_OBL_RC_ACT": 4}, "COM_OF_LOSS_T", "not read"),
    ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT", "found 0 (Position mode)"),
    ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": -1}, "COM_OBL_RC_ACT", "found -1 (Disabled)"),
    ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 3}, "COM_OBL_RC_ACT", "found 3 (Return mode)"),
    ({"COM_OF_LOSS_T": 1.0}, "COM_OBL_RC_ACT", "not read"),
    ({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4, "COM_OBL_ACT": -1}, "COM_OBL_ACT", "found -1 (Disabled)"),
])
def test_px4_bad_params_named_found_and_expected(params, name, found):
    problems = check_vehicle_params("px4", params)
    assert len(problems) == 1, problems
    p = problems[0]
    assert p.startswith(name + ":") and found in p and "expected" in p and "\n" not in p


def test_ardupilot_guid_options_thrust_bit():
    assert check_vehicle_params("ardupilot", {"GUID_OPTIONS": 8}) == []
    assert check_vehicle_params("ardupilot", {"GUID_OPTIONS": 8 | 1 | 64}) == []
    for v in (0, 7, 16):
        (p,) = check_vehicle_params("ardupilot", {"GUID_OPTIONS": v})
        assert p.startswith("GUID_OPTIONS:") and f"found {v}" in p and "bit 3" in p
    (p,) = check_vehicle_params("ardupilot", {})
    assert "not read" in p
    (p,) = check_vehicle_params("betaflight", {})
    assert p.startswith("autopilot:")


def test_preflight_passes_on_the_default_px4_vehicle():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        r = run_preflight(link, timeout_s=6.0)
    assert r.ok, r.summary()
    assert r.autopilot == "px4" and r.system_id == 1 and r.mode == "AUTO.LOITER" and not r.armed
    assert r.params == {"COM_OF_LOSS_T": pytest.approx(1.0), "COM_OBL_RC_ACT": 4.0}
    assert r.summary().startswith("preflight OK")


def test_preflight_refuses_a_px4_vehicle_configured_wrong():
    with running_vehicle(EndpointConfig(**FAST)) as (link, ep):
        link.wait_heartbeat(5.0)
        link.set_param("COM_OBL_RC_ACT", 0)          # Position mode: no RC in the lab, so no pilot
        link.set_param("COM_OF_LOSS_T", 3.0)
        r = run_preflight(link, timeout_s=6.0)
    assert not r.ok
    assert len(r.problems) == 2
    assert any(p.startswith("COM_OBL_RC_ACT: found 0 (Position mode)") for p in r.problems)
    assert any(p.startswith("COM_OF_LOSS_T: found 3 s") for p in r.problems)
    assert r.summary().startswith("preflight refused") and "\n" not in r.summary()


def test_preflight_ardupilot_default_passes_and_wrong_guid_options_is_refused():
    with running_vehicle(EndpointConfig(flavour="ardupilot", **FAST)) as (link, ep):
        r = run_preflight(link, timeout_s=6.0)
        assert r.ok and r.autopilot == "ardupilot" and r.params == {"GUID_OPTIONS": 8.0}, r.summary()
        link.set_param("GUID_OPTIONS", 0)
        r = run_preflight(link, timeout_s=6.0)
    assert not r.ok and len(r.problems) == 1 and r.problems[0].startswith("GUID_OPTIONS: found 0")


def test_preflight_without_a_vehicle_reports_instead_of_raising():
    from gcs.link import VehicleLink
    with VehicleLink("udpin:127.0.0.1:0") as link:
        r = run_preflight(link, timeout_s=0.5)
    assert not r.ok and r.autopilot is None and "no HEARTBEAT" in r.problems[0]
