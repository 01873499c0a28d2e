"""Fixtures of the MAVSDK tests (tests/sim/mavsdk_support.py has the rest); mavsdk is imported only
when a test asks for them."""

from __future__ import annotations

import pytest


@pytest.fixture()
def mavsdk_log():
    """MAVSDK's own log, kept (not printed) so a test can show what MAVSDK disliked."""
    from mavsdk import log_subscribe, log_unsubscribe
    lines = []
    log_subscribe(lambda level, msg, file, line: lines.append((level, msg)) or True)
    try:
        yield lines
    finally:
        log_unsubscribe()


@pytest.fixture()
def mavsdk_and_vehicle(mavsdk_log):
    from sim.mavlink_vehicle import EndpointConfig
    from tests.sim.mavsdk_support import FAST_TELEMETRY, mavsdk_with_vehicle
    with mavsdk_with_vehicle(EndpointConfig(**FAST_TELEMETRY)) as (system, ep, _):
        yield system, ep
