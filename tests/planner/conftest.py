from pathlib import Path

import pytest

from planner.api import plan
from planner.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="session")
def scenario():
    return lambda name: load_scenario(SCENARIOS / f"{name}.toml")


@pytest.fixture(scope="session")
def fig6_plan(scenario):
    return plan(scenario("paper-fig6"))


@pytest.fixture(scope="session")
def fig7_plan(scenario):
    return plan(scenario("paper-fig7"))
