"""What `land fly` runs: open the vehicle link, mocap, rig and planner, preflight, fly, close, review.

:func:`fly` is the same for hardware and for ``--dry-run``; :func:`dry_run` starts the software
vehicle, the NatNet emulator and the emulated rig as separate processes on 127.0.0.1
(sim.world.DryRunWorld) and calls :func:`fly` with their endpoints.
"""

from __future__ import annotations

import gc
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.flight import Flight, FlightSettings, start_planner
from gcs.rig_runner import RigRunner
import timebase


class FlyError(RuntimeError):
    """A preflight or set-up failure: ``str()`` is the one-line message for the operator."""


@dataclass(frozen=True)
class FlyEndpoints:
    """Where the parts are: a pymavlink URL, the NatNet server, the rig (None: a fixed deck)."""

    mavlink_url: str
    natnet_server: tuple[str, int]
    natnet_local_ip: str = "127.0.0.1"
    rig_config: object | None = None      # rig.config.RigConfig
    rig_bus: object | None = None         # rig.config.BusSettings
    signing_key: bytes | None = None
    baud: int = 921600


@dataclass(frozen=True)
class FlyReport:
    outcome: str
    run_dir: Path
    touchdown: dict | None
    failsafe: tuple[str, str] | None
    failsafe_t_s: float | None
    loop: dict = field(default_factory=dict)
    plans: int = 0
    replans_late: int = 0
    replans_failed: int = 0
    preflight: dict = field(default_factory=dict)


def _forward_mocap(link, mocap, body: str, seconds: float, rate_hz: float = 50.0) -> None:
    """ODOMETRY of ``body``'s mocap pose to the autopilot at ``rate_hz`` for ``seconds`` (what the
    flight loop forwards once it runs); the velocity zero: the vehicle stands on the ground."""
    import numpy as np
    import frames
    for _ in range(int(seconds * rate_hz) + 1):
        st = mocap.snapshot().body(body)
        if st is not None and st.last_tracked is not None:
            pose = st.last_tracked
            link.send_odometry(timebase.monotonic_ns() // 1000, frames.enu_to_ned(pose.p_world_m),
                               frames.q_enu_flu_to_q_ned_frd(pose.q_world_body), np.zeros(3))
        link.poll()
        timebase.sleep(1.0 / rate_hz)


def _wait(cond, timeout_s: float, step_s: float = 0.05) -> bool:
    return timebase.wait_until(cond, timeout_s, step_s=step_s)


# fly()'s thread failed: how long (flight clock) it waits for the loop to land and end before closing
CALLER_FAILED_LAND_S = 30.0


def _join_landing(th: threading.Thread, rec, limit_s: float) -> None:
    """Wait up to ``limit_s`` for the flight loop ``th`` to end (a Ctrl-C cuts it short); say so if it did not."""
    try:
        timebase.join_for(th, limit_s)
    except KeyboardInterrupt:
        pass
    if th.is_alive():
        rec.event("error", f"the flight loop had not ended {limit_s:g} s after the ground station's thread failed: "
                           "closing under it")


def fly(scenario, endpoints: FlyEndpoints, *, log_dir="logs", settings: FlightSettings = FlightSettings(),  # noqa: C901
        on_flight=None, on_wait=None, files: dict | None = None, name: str | None = None,
        live=None) -> FlyReport:
    """One landing against ``endpoints``. ``on_flight(flight)`` is called once before the loop
    starts (tests inject faults), ``on_wait(flight)`` about 4 times a second from this thread while
    it flies (the CLI's dashboard reads ``flight.status``). Ctrl-C in this thread is the interrupt
    failsafe. Raises FlyError when preflight refuses (nothing armed). ``live``: a
    flightlog.live.LiveView that is handed every message the run's log gets."""
    from flightlog.recorder import Recorder
    from gcs.link import LinkError, VehicleLink
    from gcs.mocap import MocapClient, MocapConfig, MocapError
    from gcs.preflight import check_estimator, check_link, run_preflight, stream_bytes_per_s
    # The loop thread shares the GIL with the mocap, rig and recorder threads: with Python's default
    # 5 ms switch interval a tick can wait 5 ms for it, half its period.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    rec = Recorder.create(log_dir, name or f"fly-{scenario.name}", files=files or {})
    if live is not None:
        rec.add_tee(live.tee)
        rec.event("live", f"live view (Foxglove) at {live.url}")
    link = mocap = planner = rig = None
    flight = None
    pre = {}
    try:
        rec.event("preflight", "starting the planner process")
        planner = start_planner(scenario, settings)
        try:
            link = VehicleLink(endpoints.mavlink_url, signing_key=endpoints.signing_key, baud=endpoints.baud,
                               on_message=lambda d, m, t: rec.mavlink("in" if d == "rx" else "out", m.get_msgbuf()))
            link.wait_heartbeat(10.0)
            report = run_preflight(link, timeout_s=10.0, expect=settings.preflight)
        except LinkError as exc:
            raise FlyError(str(exc)) from None
        pre = {"autopilot": report.autopilot, "mode": report.mode, "params": dict(report.params),
               "problems": list(report.problems)}
        rec.event("preflight", f"vehicle: {report.autopilot}, mode {report.mode}", **pre)
        if not report.ok:
            raise FlyError("preflight refused: " + "; ".join(report.problems))
        if report.armed:
            raise FlyError("preflight refused: the vehicle is already armed (expected disarmed on the ground)")
        # the link against the stream it must carry: a serial link's capacity, the latency, lost requests
        rtt = link.measure_round_trip(samples=10, spacing_s=0.02)
        odo_hz = settings.loop.rate_hz / settings.loop.odometry_every
        link_problems = check_link(link.kind, endpoints.baud if link.kind == "serial" else None, rtt, settings.loop.rate_hz,
                                   odo_hz, link.signing, settings.preflight)
        need = stream_bytes_per_s(settings.loop.rate_hz, odo_hz, link.signing)
        rec.event("preflight", f"link: {link.kind}, {len(rtt)} of 10 TIMESYNC answered, round trip median "
                               f"{1e3 * sorted(rtt)[len(rtt) // 2]:.1f} ms; the stream needs {need:.0f} B/s"
                  if rtt else f"link: {link.kind}, no TIMESYNC answered", rtt_s=rtt, stream_bytes_per_s=need)
        if link_problems:
            raise FlyError("preflight refused: " + "; ".join(link_problems))
        try:
            # HEARTBEAT at 5 Hz: the mode (the pilot's takeover) and the link's loss are seen within 0.2 s
            link.request_message_intervals({"ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 50,
                                            "EXTENDED_SYS_STATE": 5, "SYS_STATUS": 2, "HEARTBEAT": 5})
        except LinkError as exc:
            rec.event("preflight", f"message intervals not set: {exc}")
        host, port = endpoints.natnet_server
        mocap = MocapClient(MocapConfig(server_ip=host, local_ip=endpoints.natnet_local_ip, command_port=port,
                                        stale_after_s=settings.limits.mocap_stale_s))
        try:
            mocap.start()
        except (MocapError, OSError) as exc:
            raise FlyError(f"mocap: {exc}") from None
        if not _wait(lambda: not mocap.snapshot().is_stale(settings.vehicle_body, timebase.monotonic_ns()), 5.0):
            c = mocap.snapshot().counters
            foreign = (f"; {c.foreign} datagrams from other senders than {host}:{port} were dropped"
                       if c.foreign else "")
            raise FlyError(f"preflight refused: no fresh mocap pose of rigid body {settings.vehicle_body!r} "
                           f"(bodies seen: {sorted(mocap.snapshot().ids_by_name)}){foreign}")
        # the autopilot's estimate against mocap, on the ground, after 1 s of mocap forwarded to it
        # (its estimator has no position before): a frame or axis mismatch shows here
        _forward_mocap(link, mocap, settings.vehicle_body, 1.0)
        tel = link.wait_telemetry(lambda t: t.p_ned_m is not None and t.q_ned_frd is not None, 2.0)
        pose = mocap.snapshot().body(settings.vehicle_body).last_tracked
        est = check_estimator(tel.p_ned_m, tel.q_ned_frd, pose.p_world_m, pose.q_world_body, settings.preflight)
        if est:
            raise FlyError("preflight refused: " + "; ".join(est))
        rec.event("preflight", "the autopilot's estimate agrees with mocap")
        box = scenario.flight_box
        if box is not None and box.outside_m(pose.p_world_m) > 0.0:
            raise FlyError(f"preflight refused: the vehicle stands at {[round(float(x), 3) for x in pose.p_world_m]} m, "
                           f"outside [flight_box] {list(box.min_m)} .. {list(box.max_m)} (world ENU m)")
        if endpoints.rig_config is not None:
            rig = RigRunner(endpoints.rig_config, endpoints.rig_bus, scenario, settings.max_flight_s + 30.0, rec).start()
            if not _wait(lambda: rig.moving.is_set() or rig.fault is not None, 30.0) or not rig.moving.is_set():
                raise FlyError(f"preflight refused: the rig did not home and start moving ({rig.error or 'timeout'})")
            rec.event("preflight", "rig homed and moving")
        if not _wait(lambda: not mocap.snapshot().is_stale(settings.deck_body, timebase.monotonic_ns()), 5.0):
            raise FlyError(f"preflight refused: no fresh mocap pose of rigid body {settings.deck_body!r}")
        if not planner.wait_ready(120.0):
            raise FlyError(f"preflight refused: the planner did not start ({planner.error or 'timeout'})")
        rec.event("preflight", f"planner ready (NLP built in {planner.build_time_s:.2f} s)")
        flight = Flight(scenario, settings, link, mocap, planner, rec, rig=rig)
        if on_flight is not None:
            on_flight(flight)
        # what exists now (code, solver handles, scenario) never becomes garbage: keep the collector
        # from walking it during the flight (a full collection paused the process ~0.1-0.2 s)
        gc.collect()
        gc.freeze()
        # the loop runs in its own thread; this (main) thread takes Ctrl-C and draws the dashboard
        th = threading.Thread(target=flight.run, name="flight-loop", daemon=True)
        timebase.start(th)
        while th.is_alive():
            try:
                # a quarter of a second of the flight's clock (a dry run's may run faster or slower)
                timebase.join_for(th, 0.25)
                if on_wait is not None:
                    on_wait(flight)
            except KeyboardInterrupt:
                flight.interrupt()
            except BaseException as exc:
                # this thread failed, the loop still flies: it lands first (as for Ctrl-C), and only
                # then are the link, mocap and rig it flies with closed; the error goes on up
                flight.caller_failed(exc)
                _join_landing(th, rec, CALLER_FAILED_LAND_S)
                raise
    finally:
        if rig is not None:
            # the deck parks level before it stops, whatever ended the flight (a second Ctrl-C cuts
            # the wait short): never quick-stopped at a tilt under a vehicle that lands or has landed
            try:
                if rig.moving.is_set() and rig.fault is None:
                    rig.level("the flight ended")     # after a failsafe: already leveling, a no-op
                    _wait(lambda: rig.fault is not None or rig.leveled is not None or rig.done.is_set(), 5.0)
            except KeyboardInterrupt:
                pass
            rig.stop()
        if planner is not None:
            planner.close()
        if mocap is not None:
            mocap.close()
        if link is not None:
            link.close()
        summary = {"command": "land fly", "scenario": scenario.name, "clock": timebase.describe()}
        if flight is not None:
            from flightlog.metrics import deadline_misses
            from gcs.loop import period_stats
            loop = period_stats(flight.loop_record) if flight.loop_record is not None and flight.loop_record.ticks > 1 else {}
            if flight.sent_ns:      # the review's definition, over the same setpoints it reads
                sched_ns, sent_ns = np.asarray(flight.sent_ns, np.int64).T
                loop.update(deadline_misses(sched_ns * 1e-9, sent_ns * 1e-9))
            summary.update({"outcome": flight.outcome, "touchdown": flight.touchdown,
                            "failsafe": list(flight.failsafe) if flight.failsafe else None,
                            "loop": loop, "plans": flight.plans_accepted, "replans_late": flight.replans_late,
                            "replans_failed": flight.replans_failed, "preflight": pre})
        if rig is not None and rig.can_frames is not None:
            summary["rig_can_log"] = {"frames": rig.can_frames, "dropped": rig.can_dropped}
        if rig is not None and rig.stream_figures is not None:
            summary["rig"] = rig.stream_figures
        run_dir = rec.close(summary)
        sys.setswitchinterval(switch)
        gc.unfreeze()
    fs_t = None
    if flight.failsafe_t_ns is not None:
        fs_t = (flight.failsafe_t_ns - flight.t_start_ns) * 1e-9
    return FlyReport(flight.outcome, run_dir, flight.touchdown, flight.failsafe, fs_t, summary.get("loop", {}),
                     flight.plans_accepted, flight.replans_late, flight.replans_failed, pre)


def _add_to_summary(run_dir: Path, key: str, value) -> None:
    """Put ``value`` under ``key`` of a closed run's summary.json (what is known only after it closed)."""
    import json
    import os
    path = Path(run_dir) / "summary.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    data[key] = {**data.get(key, {}), **value} if isinstance(data.get(key), dict) else value
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


DRY_RUN_DIR_PREFIX = "land-dry-run-"     # a dry run's scratch directory in the system's temp directory


def dry_run(scenario, *, log_dir="logs", settings: FlightSettings = FlightSettings(), workdir=None,
            on_flight=None, on_wait=None, on_world=None, files: dict | None = None, mass_scale: float = 1.0,
            wind_mps=(0.0, 0.0, 0.0), settle_s: float = 0.3, clock_rate: float | None = 1.0, live=None,
            mocap=None) -> tuple[FlyReport, dict | None]:
    """`land fly --dry-run`: the world as separate processes, then :func:`fly` against it.
    Returns the flight's report and the software vehicle's own (true) report, read ``settle_s``
    after the flight (longer to see what the autopilot does on its own after a failsafe).
    ``clock_rate``: every process on one lockstep clock at most this many times real time (0: as
    fast as possible); None: free-running on the host's clock (sim.world.DryRunWorld). ``mocap``: the
    NatNet emulator's sim.natnet_server.EmulatorConfig (noise, latency; None: its defaults)."""
    import tempfile
    from sim.world import DryRunWorld, WorldError
    from timebase.lifetime import claim_dir, remove_orphaned_dirs
    tmp = None
    if workdir is None:
        # what a dry run killed with SIGKILL left (it cannot clean up after itself) goes first
        remove_orphaned_dirs(tempfile.gettempdir(), DRY_RUN_DIR_PREFIX)
        tmp = tempfile.TemporaryDirectory(prefix=DRY_RUN_DIR_PREFIX)
        workdir = tmp.name
        claim_dir(workdir)
    try:
        world = DryRunWorld(scenario, workdir=Path(workdir), mass_scale=mass_scale, wind_mps=wind_mps,
                            clock_rate=clock_rate, join_clock=True, **({} if mocap is None else {"mocap": mocap}))
        with world:   # starts the clock and the three processes; stops them on the way out, Ctrl-C included
            if on_world is not None:
                on_world(world)
            ep = world.endpoints
            report = fly(scenario, FlyEndpoints(ep.mavlink_url, tuple(ep.natnet_server), rig_config=ep.rig_config,
                                                rig_bus=ep.rig_bus),
                         log_dir=log_dir, settings=settings, on_flight=on_flight, on_wait=on_wait, files=files,
                         name=f"fly-dry-run-{scenario.name}", live=live)
            timebase.sleep(settle_s)
            truth = world.read_vehicle_report()
            # the emulated rig's own stand-stills, next to the vehicle's (the free-running world only: a lockstep one has no stalls)
            rig_report = world.read_rig_report()
            truth["rig_sync_stalls"] = rig_report.get("sync_stalls", [])
            truth["deck"] = rig_report.get("deck", [])     # [s, heave m, roll rad, pitch rad], 10 Hz
        if world.clock_report:
            truth["clock"] = world.clock_report
            _add_to_summary(report.run_dir, "clock", world.clock_report)
        return report, truth
    except WorldError as exc:
        raise FlyError(f"dry run: {exc}") from None
    finally:
        if tmp is not None:
            tmp.cleanup()
