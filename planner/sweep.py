"""The paper's Fig. 5: t_f and solve time against the number of samples N."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planner.api import plan
from planner.scenario import Scenario


@dataclass(frozen=True)
class SweepRow:
    segments: int
    t_f_s: float          # nan when the solve failed
    solve_time_s: float   # wall time of guess + solve (build excluded; reported apart)
    build_time_s: float
    iterations: int
    status: str
    max_violation: float


def parse_range(text: str) -> list[int]:
    """'20:300:20' -> [20, 40, ..., 300]; '185' -> [185]; raises ValueError with what was expected."""
    parts = text.split(":")
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        raise ValueError(f"--segments {text!r}: expected START:STOP:STEP or one whole number") from None
    if len(nums) == 1:
        nums = [nums[0], nums[0], 1]
    if len(nums) != 3 or nums[2] <= 0 or nums[0] < 5 or nums[1] < nums[0] or nums[1] > 2000:
        raise ValueError(f"--segments {text!r}: expected START:STOP:STEP with 5 <= START <= STOP <= 2000, STEP > 0")
    return list(range(nums[0], nums[1] + 1, nums[2]))


def sweep(scenario: Scenario, segments: list[int], on_progress=None) -> list[SweepRow]:
    rows = []
    for n in segments:
        if on_progress:
            on_progress(f"N = {n}")
        r = plan(scenario, n)
        rows.append(SweepRow(n, r.t_f_s if r.solved else float("nan"), r.solve_time_s, r.build_time_s,
                             r.iterations, r.status, r.check.max_violation))
    return rows


def write_sweep_csv(rows: list[SweepRow], path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        f.write("segments,t_f_s,solve_time_s,build_time_s,iterations,status,max_violation\n")
        for r in rows:
            f.write(f"{r.segments},{r.t_f_s:.9g},{r.solve_time_s:.6f},{r.build_time_s:.6f},{r.iterations},{r.status},{r.max_violation:.3g}\n")
