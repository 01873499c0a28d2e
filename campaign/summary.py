"""What a campaign's results say: the share within the aims with its Wilson interval, the touchdown
errors' median, 95th percentile and maximum, the failures by reason, per base scenario; the share
within the aims by bins of an input (deck phase, the deck's vertical speed at touchdown) and the
worst cases. Pure: rows in (the dicts of results.jsonl, campaign.case.CaseResult.row), dicts out."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from campaign.case import AIM_ATTITUDE_DEG, AIM_POSITION_M, AIM_SPEED_MPS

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
    # exactly 0 (1) at 0 (n) successes: c - h (c + h) is so only up to rounding (1 - 1e-16 at 4 of 4)
    return (0.0 if successes == 0 else max(0.0, c - h)), (1.0 if successes == n else min(1.0, c + h))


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
                       "p95": float(np.percentile(v, 95)) if len(v) else None,
                       "max": float(np.max(v)) if len(v) else None, "n": int(len(v))}
    failures = Counter(r["outcome"] for r in rows if r["outcome"] != "landed")
    return {"cases": n, "landed": landed, "success_rate": landed / n if n else None,
            "success_rate_wilson95": [lo, hi], "touchdown_errors": errors,
            "failures": dict(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0])))}


def one_row_per_case(rows: list[dict]) -> list[dict]:
    """The rows sorted by case, one per case: a case seen twice (a resumed run) counts once, its last row."""
    by_case = {}
    for r in rows:
        by_case[r["case"]] = r
    return [by_case[k] for k in sorted(by_case)]


def summarize(rows: list[dict], name: str = "", ran: int = 0) -> dict:
    """The summary of every row (one per case; a case seen twice counts once, its last row)."""
    rows = one_row_per_case(rows)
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
    # over the cases that were fitted (a row of an older version has no estimate)
    est = [r["estimate_time_s"] for r in rows if r.get("estimate_fitted")]
    out["estimate_time_s_median"] = float(np.median(est)) if est else None
    out["estimate_failures"] = sum(1 for r in rows if r.get("estimate_fitted") is False)
    pred = [abs(r["deck_prediction_error_m"]) for r in rows if r.get("deck_prediction_error_m") is not None]
    out["deck_prediction_error_m_median"] = float(np.median(pred)) if pred else None
    out["deck_prediction_error_m_max"] = float(np.max(pred)) if pred else None
    out["replans"] = sum(int(r.get("replans") or 0) for r in rows)      # flown, over every case
    out["replans_late"] = sum(int(r.get("replans_late") or 0) for r in rows)
    out["fly_time_s_median"] = float(np.median(fly)) if fly else None
    out["closed_loop_x_real_time"] = float(sum(sim) / sum(fly)) if fly else None
    return out


@dataclass(frozen=True)
class Bin:
    lo: float
    hi: float
    cases: int
    landed: int
    success_rate: float | None        # None: an empty bin
    wilson95: tuple[float, float]


def binned_success(rows: list[dict], key: str, edges) -> list[Bin]:
    """The share within the aims in each bin [edges[i], edges[i+1]) of ``row[key]`` (the last bin
    closed on the right); rows without the key (None) or outside the edges are left out."""
    edges = [float(x) for x in edges]
    counts = [[0, 0] for _ in edges[:-1]]
    for r in one_row_per_case(rows):
        x = r.get(key)
        if x is None or not edges[0] <= x <= edges[-1]:
            continue
        i = min(int(np.searchsorted(edges, x, side="right")) - 1, len(counts) - 1)
        counts[i][0] += 1
        counts[i][1] += r["outcome"] == "landed"
    return [Bin(lo, hi, n, k, k / n if n else None, wilson_interval(k, n))
            for (lo, hi), (n, k) in zip(zip(edges[:-1], edges[1:]), counts)]


def aim_ratio(row: dict) -> float:
    """How far a case is from the aims: the largest of each touchdown error over its aim (>= 1: outside
    them; the speed as its magnitude); infinite for a case that did not touch down."""
    e = (row.get("touchdown_position_error_m"), row.get("touchdown_relative_velocity_mps"),
         row.get("touchdown_attitude_error_deg"))
    if any(v is None for v in e):
        return math.inf
    return max(e[0] / AIM_POSITION_M, abs(e[1]) / AIM_SPEED_MPS, e[2] / AIM_ATTITUDE_DEG)


def worst_cases(rows: list[dict], k: int = 10) -> list[dict]:
    """The ``k`` cases furthest from the aims (:func:`aim_ratio`, largest first; those with no touchdown
    first, by case); ties by case."""
    ranked = sorted(one_row_per_case(rows), key=lambda r: (-aim_ratio(r), r["case"]))
    return ranked[:max(0, k)]


def _cell_rate(g: dict) -> str:
    lo, hi = g["success_rate_wilson95"]
    return "-" if g["success_rate"] is None else f"{100 * g['success_rate']:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})"


def _cell_errors(e: dict, scale: float, fmt: str) -> str:
    if e["median"] is None:
        return "-"
    return " / ".join(f"{e[k] * scale:{fmt}}" for k in ("median", "p95", "max"))


def summary_table(s: dict) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """The summary as text cells, for the terminal and the HTML report alike: (the groups: each base
    scenario, and "all" with more than one; rows of (label, one cell per group))."""
    groups = list(s["by_scenario"].items()) + ([("all", s)] if len(s["by_scenario"]) > 1 else [])
    err = lambda k, sc, f: lambda g: _cell_errors(g["touchdown_errors"][k], sc, f)  # noqa: E731
    rows = [("cases", lambda g: str(g["cases"])), ("within the aims", lambda g: str(g["landed"])),
            ("share (Wilson 95 %)", _cell_rate),
            ("position error cm, median / p95 / max", err("touchdown_position_error_m", 100.0, ".2f")),
            ("speed m/s, median / p95 / max", err("touchdown_relative_velocity_mps", 1.0, ".3f")),
            ("attitude error deg, median / p95 / max", err("touchdown_attitude_error_deg", 1.0, ".2f"))]
    return [name for name, _ in groups], [(label, [f(g) for _, g in groups]) for label, f in rows]
