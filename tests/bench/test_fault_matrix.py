"""The fault matrix's data and a reduced set of its cells (`make faults` runs them all)."""

from __future__ import annotations

import pytest

from bench.fault_matrix import EXPECTED, FAULTS, PHASES, PROCESSES, Expect, Observed, _merge, agrees, run_cell, table
from planner.scenario import load_scenario, scenarios_dir


def test_every_cell_has_an_expected_outcome_and_stops_change_nothing():
    assert set(EXPECTED) == {(p, f, ph) for p in PROCESSES for f in FAULTS for ph in PHASES}
    assert set(FAULTS) >= {"cut", "corrupt"} and "gcs" in PROCESSES
    assert all(e == Expect("landed") for (p, f, ph), e in EXPECTED.items() if f.startswith("stop"))
    assert all(e == Expect("killed") for (p, f, ph), e in EXPECTED.items() if f == "kill" and p == "gcs")
    kills = {k: e for k, e in EXPECTED.items() if k[1] == "kill" and k[0] != "gcs"}
    assert all(e.within_s is not None for (p, f, ph), e in kills.items() if e.outcome not in ("refused", "landed"))
    assert all(e == Expect("landed") for (p, f, ph), e in kills.items() if ph == "deck" and p != "vehicle")
    # a failsafe is always expected within a time; MAVLink's CRC makes a corrupting vehicle a silent one
    assert all(e.within_s is not None for e in EXPECTED.values() if e.outcome not in ("refused", "landed", "killed"))
    assert all(EXPECTED[("vehicle", "corrupt", ph)] == EXPECTED[("vehicle", "cut", ph)] for ph in PHASES)


def test_agreement_needs_the_outcome_the_time_and_the_injection():
    e = Expect("mocap_stale", 0.23)
    assert agrees(e, Observed("mocap_stale", 0.21))
    assert not agrees(e, Observed("mocap_stale", 0.25))          # too late
    assert not agrees(e, Observed("heartbeat_lost", 0.21))       # another failsafe
    assert not agrees(e, Observed("mocap_stale", None))          # no time measured
    assert not agrees(Expect("landed"), Observed("landed", None, injected=False))
    assert not agrees(Expect("landed"), Observed("landed", None, records=("run.mcap: no message read back",)))
    assert not agrees(Expect("landed"), Observed("landed", None, records=None))     # records never read
    either = Expect("pilot_takeover|planner_failed", 1.22)
    assert agrees(either, Observed("planner_failed", 0.5)) and agrees(either, Observed("pilot_takeover", 1.1))
    assert not agrees(either, Observed("mocap_stale", 0.5))
    assert "**no**" in table([(("rig", "kill", "hover"), e, Observed("landed", None))])


@pytest.fixture(scope="module")
def lab():
    return load_scenario(scenarios_dir() / "lab-deck.toml")


# cells no other test covers: the vehicle's process killed (the failsafe tests fade its downlink
# instead), mocap killed between touchdown and disarm (it lifted the vehicle off the deck with a
# climb-away before gcs.phase.judged_health), and the planner's answers corrupted while the plan is
# flown (a pickle with a byte inverted came out of the channel as an object before its CRC-32)
@pytest.mark.parametrize("cell", [("vehicle", "kill", "hover"), ("mocap", "kill", "deck"),
                                  ("planner", "corrupt", "landing")])
def test_a_cell_of_the_matrix_comes_out_as_expected(lab, cell):
    o = run_cell(lab, *cell)
    assert agrees(EXPECTED[cell], o), (EXPECTED[cell], o)
    assert o.records == (), o.records      # every record read back to the fault, the review says what and when


def test_a_partial_run_replaces_its_rows_and_keeps_the_others_in_the_matrix_order():
    old = ("| process | fault | phase | expected | observed | records | agrees |\n|---|---|---|---|---|---|---|\n"
           "| rig | kill | hover | e | o | read back | yes |\n| planner | kill | hover | e | o | read back | **no** |\n"
           "| mocap | kill | hover | e | o | yes |\n")      # a row of a run before the records column
    merged = _merge(old, ["| planner | kill | hover | e | o2 | read back | yes |",
                          "| mocap | kill | deck | e | o | read back | yes |"])
    assert merged == ["| planner | kill | hover | e | o2 | read back | yes |",
                      "| mocap | kill | hover | e | o | not read (an earlier run) | yes |",
                      "| mocap | kill | deck | e | o | read back | yes |",
                      "| rig | kill | hover | e | o | read back | yes |"]


def test_every_note_is_of_a_cell_of_the_matrix():
    from bench.fault_matrix import NOTES, notes
    assert NOTES and set(NOTES) <= set(EXPECTED)
    assert all(f"- {p} {f} {ph}: " in notes() for p, f, ph in NOTES)
