"""Shared fixtures: synthetic runs written once per session through the real Recorder."""

from __future__ import annotations

import pytest

from flightlog.recorder import RecorderSettings
from flightlog.synthetic import SyntheticFlight, write_synthetic_flight, write_synthetic_rig_move

# Small chunks so a truncated file has many complete chunks to recover.
SMALL_CHUNKS = RecorderSettings(chunk_size_bytes=8 * 1024)


@pytest.fixture(scope="session")
def flight(tmp_path_factory):
    """(run_dir, FlightTruth) of a synthetic landing."""
    return write_synthetic_flight(tmp_path_factory.mktemp("flight"), SyntheticFlight(seed=7), settings=SMALL_CHUNKS)


@pytest.fixture(scope="session")
def rig_move(tmp_path_factory):
    """(run_dir, RigTruth) of a synthetic rig move."""
    return write_synthetic_rig_move(tmp_path_factory.mktemp("rig"), settings=SMALL_CHUNKS)
