"""What a campaign's results say: the share within the aims with its Wilson interval, the touchdown
errors' median and 95th percentile, the failures by reason, per base scenario. Pure: rows in (the
dicts of results.jsonl, campaign.case.CaseResult.row), a dict out."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

ERRORS = (("touchdown_position_error_m", "m"), ("touchdown_relative_velocity_mps", "m/s"),
          ("touchdown_attitude_error_deg", "deg"))


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) of a success rate: unlike p +- z sqrt(p(1-p)/n)
    it stays inside [0, 1] and is not zero-width at 0 or n successes."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _group(rows: list[dict]) -> dict:
    n = len(rows)
    landed = sum(1 for r in rows if r["outcome"] == "landed")
    lo, hi = wilson_interval(landed, n)
    errors = {}
    for key, _ in ERRORS:
        # over the cases that touched the deck (a case with no contact has no touchdown error);
        # the speed as its magnitude
        v = np.array([abs(r[key]) for r in rows if r.get(key) is not None], float)
        errors[key] = {"median": float(np.median(v)) if len(v) else None,
                       "p95": float(np.percentile(v, 95)) if len(v) else None, "n": int(len(v))}
    failures = Counter(r["outcome"] for r in rows if r["outcome"] != "landed")
    return {"cases": n, "landed": landed, "success_rate": landed / n if n else None,
            "success_rate_wilson95": [lo, hi], "touchdown_errors": errors,
            "failures": dict(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0])))}


def summarize(rows: list[dict], name: str = "", ran: int = 0) -> dict:
    """The summary of every row (one per case; a case seen twice counts once, its last row)."""
    by_case = {}
    for r in rows:
        by_case[r["case"]] = r
    rows = [by_case[k] for k in sorted(by_case)]
    out = {"campaign": name, "ran": ran, **_group(rows)}
    scenarios = sorted({r["scenario"] for r in rows})
    out["by_scenario"] = {s: _group([r for r in rows if r["scenario"] == s]) for s in scenarios}
    reasons = Counter(f"{r['outcome']}: {r['reason']}" if r.get("reason") else r["outcome"]
                      for r in rows if r["outcome"] != "landed")
    out["failure_reasons"] = dict(sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])))
    timing = [r.get("solve_time_s") for r in rows if r.get("solve_time_s") is not None]
    fly = [r.get("fly_time_s") for r in rows if r.get("fly_time_s")]
    sim = [r.get("simulated_s") for r in rows if r.get("fly_time_s")]
    out["solve_time_s_median"] = float(np.median(timing)) if timing else None
    out["fly_time_s_median"] = float(np.median(fly)) if fly else None
    out["closed_loop_x_real_time"] = float(sum(sim) / sum(fly)) if fly else None
    return out
