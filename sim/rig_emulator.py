"""The software rig: three emulated CiA 402 drives (heave stepper, roll and pitch servos) on one
python-can bus, whose deck pose (forward kinematics of the physical axis positions) is what the
real deck would do. The mocap emulator reports :meth:`SoftwareRig.deck_world_pose`.

Physical axis coordinates: the heave stepper starts ``start_heave_above_switch_m`` above its
negative limit switch (where the heave is ``heave.home_position``); the servos have absolute
encoders and rest at ``home_position`` (homing methods 35/37 take the current position).
Un-homed drives report arbitrary positions (an encoder offset), as real incremental ones do.
"""

from __future__ import annotations

import threading

import can
import canopen

from rig.config import RigConfig
from rig.kinematics import DeckPose, deck_world_pose, forward_kinematics
from sim.cia402_emulator import CiA402Emulator, DriveModel
import timebase


class SoftwareRig:
    """Emulated rig on its own bus object of ``interface``/``channel`` (``virtual``: in-process),
    or on ``bus``, a python-can bus opened by the caller (e.g. :class:`rig.udp_can.UdpCanBus` in
    the dry-run world); the rig shuts it down on :meth:`close`."""

    def __init__(self, cfg: RigConfig, channel: str | None = None, *, interface: str = "virtual",
                 clock=timebase.monotonic, tick_s: float = 0.002, start_heave_above_switch_m: float = 0.02,
                 bus: can.BusABC | None = None):
        self.cfg = cfg
        self.clock = clock
        self.tick_s = tick_s
        self.bus = bus if bus is not None else can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self.network = canopen.Network(self.bus)
        self.network.connect()
        self.drives: dict[str, CiA402Emulator] = {}
        for k, ax in enumerate(cfg.axes):
            if ax.homing_method in (17, 18):
                x0 = start_heave_above_switch_m * ax.counts_per_unit
                if ax.homing_method == 18:
                    x0 = -x0
            else:
                x0 = ax.home_position * ax.counts_per_unit
            model = DriveModel(x=x0, encoder_offset=1000.0 * (k + 1) + 345.0,
                               positive_switch=(ax.travel[1] - ax.travel[0]) * ax.counts_per_unit)
            self.drives[ax.name] = CiA402Emulator(self.network, ax.node_id, eds=ax.eds, name=ax.name,
                                                  clock=clock, model=model)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # called as after_tick(k) in the drives' thread after their k-th step (k from 1): what
        # samples the drives (the dry run's deck truth) reads them settled at the same instant
        self.after_tick = None

    def start(self) -> "SoftwareRig":
        for d in self.drives.values():
            d.boot()
        self._thread = threading.Thread(target=self._run, name="software-rig", daemon=True)
        timebase.start(self._thread)
        return self

    def _run(self):
        # off the SYNCs' and the deck truth's instants (multiples of 2 ms), so each reads a settled drive
        ticker = timebase.Ticker(self.tick_s, phase_s=0.001)
        k = 0
        with timebase.participant("software-rig"):
            while not self._stop.is_set():
                ticker.wait()
                for d in self.drives.values():
                    d.advance()
                k += 1
                if self.after_tick is not None:
                    self.after_tick(k)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            timebase.join(self._thread, 2.0)    # a participant: it must reach its next instant to stop
        for d in self.drives.values():
            d.close()
        # the notifier's receive thread waits on the clock: let it move, or stop() waits its 5 s out
        with timebase.released():
            self.network.disconnect()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ what the deck does
    def true_joints(self) -> tuple[float, float, float]:
        """Physical joint positions (heave m, roll servo rad, pitch servo rad)."""
        return self.true_state()[0]

    def true_state(self) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """(joint positions, joint rates, t_s): the physical joints as one state of the drives'
        clock (``clock``, s). Each drive is read with the time its model was advanced to and carried
        by its rate to the latest of those: read at the time of reading, the deck's positions were
        0-2.6 ms old (the drives' thread advances them every ``tick_s``), ~1 mm of jitter at 1 m/s."""
        raw = []
        for ax in self.cfg.axes:
            d = self.drives[ax.name]
            with d.lock:
                raw.append((d.model.x, 0.0 if d.model.stalled else d.model.v, d.model.time_s))
        t_s = max(r[2] for r in raw)
        joints, rates = [], []
        for ax, (x, v, t) in zip(self.cfg.axes, raw):
            x = x + v * (t_s - t)
            d = self.drives[ax.name]
            if ax.homing_method == 17:
                joints.append(ax.home_position + x / ax.counts_per_unit)
            elif ax.homing_method == 18:
                joints.append(ax.home_position + (x - d.model.positive_switch) / ax.counts_per_unit)
            else:
                joints.append(x / ax.counts_per_unit)
            rates.append(v / ax.counts_per_unit)
        return tuple(joints), tuple(rates), t_s

    def deck_pose(self) -> DeckPose:
        return forward_kinematics(self.cfg, self.true_joints())

    def deck_world_pose(self):
        """(p_world_m, q_world_deck) of the deck centre: what motion capture would see."""
        return deck_world_pose(self.cfg, self.deck_pose())

    def true_joint_rates(self) -> tuple[float, float, float]:
        """Physical joint velocities (heave m/s, roll servo rad/s, pitch servo rad/s); 0 for a jammed axis."""
        return self.true_state()[1]
