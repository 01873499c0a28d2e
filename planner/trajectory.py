"""The planned trajectory as sampled arrays, and its CSV export (contract in docs/planner.md).

World frame ENU (z up); body rates in the body frame FLU; thrust (N) along body z and torques (N m)
are the feedforward input u* of the paper's eq. (19).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CSV_HEADER = (
    "t_s,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,ax_mps2,ay_mps2,az_mps2,roll_rad,pitch_rad,yaw_rad,"
    "p_radps,q_radps,r_radps,thrust_n,tau_x_nm,tau_y_nm,tau_z_nm"
).split(",")


@dataclass(frozen=True)
class Trajectory:
    """N samples of x* and u*; every array has N rows."""

    t_s: np.ndarray                 # (N,)   s since the plan's start
    position_m: np.ndarray          # (N, 3) world
    velocity_mps: np.ndarray        # (N, 3) world
    acceleration_mps2: np.ndarray   # (N, 3) world
    euler_rad: np.ndarray           # (N, 3) roll, pitch, yaw, Z-Y-X
    body_rate_radps: np.ndarray     # (N, 3) p, q, r (body FLU)
    thrust_n: np.ndarray            # (N,)
    torque_nm: np.ndarray           # (N, 3) body

    @property
    def t_f_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def n(self) -> int:
        return int(self.t_s.shape[0])

    def as_table(self) -> np.ndarray:
        """(N, 20) array in CSV column order."""
        return np.column_stack([self.t_s, self.position_m, self.velocity_mps, self.acceleration_mps2,
                                self.euler_rad, self.body_rate_radps, self.thrust_n, self.torque_nm])

    @staticmethod
    def from_table(a: np.ndarray) -> "Trajectory":
        a = np.asarray(a, dtype=float)
        return Trajectory(a[:, 0].copy(), a[:, 1:4].copy(), a[:, 4:7].copy(), a[:, 7:10].copy(),
                          a[:, 10:13].copy(), a[:, 13:16].copy(), a[:, 16].copy(), a[:, 17:20].copy())

    def sample(self, t_s: float) -> dict:
        """Reference at time t_s (clamped to the plan), linear between samples."""
        t = float(np.clip(t_s, self.t_s[0], self.t_s[-1]))
        row = np.array([np.interp(t, self.t_s, col) for col in self.as_table().T])
        tr = Trajectory.from_table(row[None, :])
        return {"t_s": t, "position_m": tr.position_m[0], "velocity_mps": tr.velocity_mps[0],
                "acceleration_mps2": tr.acceleration_mps2[0], "euler_rad": tr.euler_rad[0],
                "body_rate_radps": tr.body_rate_radps[0], "thrust_n": float(tr.thrust_n[0]),
                "torque_nm": tr.torque_nm[0]}


def write_csv(traj: Trajectory, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for row in traj.as_table():
            w.writerow([f"{x:.9g}" for x in row])
    return path


class TrajectoryFileError(ValueError):
    pass


def read_csv(path: str | Path) -> Trajectory:
    """Read a trajectory CSV; raises :class:`TrajectoryFileError` with a one-line message."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise TrajectoryFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not rows or [h.strip() for h in rows[0]] != CSV_HEADER:
        raise TrajectoryFileError(f"{path}: header: expected {','.join(CSV_HEADER)}")
    try:
        a = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    except ValueError as exc:
        raise TrajectoryFileError(f"{path}: a row is not numbers ({exc})") from None
    if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] != len(CSV_HEADER):
        raise TrajectoryFileError(f"{path}: expected at least 2 rows of {len(CSV_HEADER)} numbers")
    return Trajectory.from_table(a)
