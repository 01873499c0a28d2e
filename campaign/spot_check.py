"""Spot checks: a campaign's case flown again as a full `land fly --dry-run` (the flight's processes,
sockets and lockstep clock: gcs.fly.dry_run), beside its socket-free closed-loop record.

What the dry run is given of the case: its scenario (campaign.case.case_scenario: the start offset,
the deck's motion shifted by its phase), N, the true vehicle's mass scale, the steady wind, and the
NatNet emulator's position and angle noise and latency (sim.natnet_server.EmulatorConfig, seeded
from the case's flight seed). What it is not: the wind's gusts and the velocity noise (the dry
run's vehicle has a steady wind; NatNet sends poses only), the deck's dropouts (the emulator drops
every body's poses alike); the angle noise applies to the vehicle's poses too. The flight takes off
and waits for its deck estimate at its own times, so its touchdown meets the deck at another point
of its cycle than the closed loop's: a spot check compares the outcome and the size of the errors,
not the same instant. The touchdown figures are the software vehicle's truth (its first contact),
the closed loop's measure; the flight's own outcome (``dry_run_flight_outcome``: "landed" or what
ended it) comes with them.

The spot checks run in the client process after the campaign's cases, one after another (each
starts its own world of processes on 127.0.0.1); each is one line of ``OUT/spot_checks.jsonl`` as it
finishes (a resumed campaign skips those done), its run folder under ``OUT/spot-checks/``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from campaign.case import case_scenario, judge
from campaign.spec import CaseSpec

SPOT_CHECKS = "spot_checks.jsonl"
SPOT_DIR = "spot-checks"
MAX_SPOT_CHECKS = 100
# the closed loop's figures shown beside a spot check's
CLOSED_LOOP_KEYS = ("outcome", "reason", "touchdown_position_error_m", "touchdown_relative_velocity_mps",
                    "touchdown_attitude_error_deg", "time_to_land_s")


def dry_run_mocap(case: CaseSpec):
    """The NatNet emulator's configuration for the case's mocap (noise, latency, its seed)."""
    from sim.natnet_server import EmulatorConfig
    i = case.inputs
    return EmulatorConfig(position_noise_m=i.mocap_position_noise_m, angle_noise_rad=math.radians(i.mocap_angle_noise_deg),
                          latency_s=i.mocap_delay_s, seed=i.flight_seed % 2 ** 32)


def spot_check(case: CaseSpec, log_dir: Path) -> dict:
    """Fly ``case`` as a lockstep dry run (as fast as the host allows) into ``log_dir``; its record:
    ``case``, the flight's outcome and failsafe, the truth's touchdown judged against the aims
    (``dry_run_outcome``, ``dry_run_reason``, ``dry_run_touchdown_*``), the run folder and the wall seconds."""
    from gcs.flight import FlightSettings
    from gcs.fly import FlyError, dry_run

    i = case.inputs
    a = math.radians(i.wind_direction_deg)
    wind = (i.wind_speed_mps * math.cos(a), i.wind_speed_mps * math.sin(a), 0.0)
    t0 = time.perf_counter()
    rec = {"case": i.index}
    try:
        report, truth = dry_run(case_scenario(case), log_dir=log_dir, settings=FlightSettings(segments=i.planner_segments),
                                mass_scale=i.mass_scale, wind_mps=wind, clock_rate=0.0, mocap=dry_run_mocap(case))
    except FlyError as exc:         # refused in preflight, or the world did not start
        return {**rec, "dry_run_flight_outcome": "error", "dry_run_outcome": "error", "dry_run_reason": "FlyError",
                "dry_run_detail": str(exc).splitlines()[0][:300], "dry_run_wall_s": time.perf_counter() - t0}
    c = (truth or {}).get("contacts") or []
    c = c[0] if c else None
    pos = c["position_error_plane_m"] if c else None
    spd = c["relative_normal_speed_mps"] if c else None
    att = math.degrees(c["attitude_error_rad"]) if c else None
    outcome, reason, detail = judge(c["surface"] if c else None, pos, spd, att)
    if c is None:
        detail = f"no contact ({report.outcome})"
    return {**rec, "dry_run_flight_outcome": report.outcome,
            "dry_run_failsafe": None if report.failsafe is None else ": ".join(report.failsafe),
            "dry_run_outcome": outcome, "dry_run_reason": reason, "dry_run_detail": detail,
            "dry_run_touchdown_surface": c["surface"] if c else None, "dry_run_touchdown_position_error_m": pos,
            "dry_run_touchdown_relative_velocity_mps": spd, "dry_run_touchdown_attitude_error_deg": att,
            "dry_run_plans": report.plans, "dry_run_replans_late": report.replans_late,
            "dry_run_run_dir": str(report.run_dir), "dry_run_wall_s": time.perf_counter() - t0}


def read_spot_checks(path: Path) -> list[dict]:
    """The records of a spot_checks.jsonl (a last line cut short by a kill left out)."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def spot_check_table(spot: list[dict], rows: list[dict]) -> list[dict]:
    """One dict per spot-checked case, by case (its last record): the dry run's figures and, prefixed
    ``closed_loop_``, the closed loop's (:data:`CLOSED_LOOP_KEYS`; None when the case has no row)."""
    from campaign.summary import one_row_per_case
    by_case = {r["case"]: r for r in one_row_per_case(rows)}
    last = {s["case"]: s for s in spot}
    return [{**{f"closed_loop_{k}": by_case.get(c, {}).get(k) for k in CLOSED_LOOP_KEYS}, **last[c]} for c in sorted(last)]


def run_spot_checks(cases: list[CaseSpec], out_dir: Path, on_done=None) -> int:
    """Spot-check each of ``cases`` not yet in ``out_dir``'s spot_checks.jsonl, appending each record
    as it finishes; ``on_done(record, finished, total)`` told. Returns how many ran."""
    out_dir = Path(out_dir)
    done = {s["case"] for s in read_spot_checks(out_dir / SPOT_CHECKS)}
    todo = [c for c in cases if c.inputs.index not in done]
    with open(out_dir / SPOT_CHECKS, "a", encoding="utf-8") as fh:
        for k, case in enumerate(todo):
            rec = spot_check(case, out_dir / SPOT_DIR)
            fh.write(json.dumps(rec, allow_nan=False) + "\n")
            fh.flush()
            if on_done is not None:
                on_done(rec, k + 1, len(todo))
    return len(todo)
