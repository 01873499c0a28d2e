"""The ground station's command line: Typer apps only (parse, call one function, render with rich).

Every user mistake ends in one line on stderr and exit code 2; a failed solve or run, exit code 1.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

import cli_render as render


_CONTEXT = {"help_option_names": ["-h", "--help"]}
land_app = typer.Typer(help="Time-optimal landing onto moving platforms: plan, fly, review.",
                       no_args_is_help=True, add_completion=True, pretty_exceptions_enable=False,
                       context_settings=_CONTEXT)
rig_app = typer.Typer(help="Drive the landing deck (heave stepper, roll and pitch servos) over CAN.",
                      no_args_is_help=True, add_completion=True, pretty_exceptions_enable=False,
                      context_settings=_CONTEXT)

# no emoji codes: a user's text (a path, an address such as HOST:abc) is printed as it is
out = Console(emoji=False)
err = Console(stderr=True, emoji=False)

_RIG_EXITS = ("Exit codes: 0 done; 1 the rig faulted or stopped, or Ctrl-C (it was quick-stopped); 2 bad input, "
              "or a target beyond the rig's limits.")


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version
        try:
            v = version("landing-gcs")
        except PackageNotFoundError:
            v = "(not installed)"
        out.print(f"landing-gcs {v}", markup=False, highlight=False)
        raise typer.Exit(0)


_VERSION = typer.Option(False, "--version", callback=_print_version, is_eager=True, help="Print the version and exit.")


@land_app.callback()
def _land_root(version: bool = _VERSION) -> None:
    pass


@rig_app.callback()
def _rig_root(version: bool = _VERSION) -> None:
    pass


def fail(message: str, code: int = 2) -> None:
    """Print one line naming what was wrong and exit (2: the user's input, 1: a failed run)."""
    err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


# ==== planner =================================================================================

def _load_scenario_or_fail(path: Optional[Path]):
    from planner.scenario import ScenarioError, default_scenario_path, load_scenario
    try:
        return load_scenario(path or default_scenario_path())
    except ScenarioError as exc:
        fail(str(exc))


def _check_out_dir(path: Optional[Path], option: str) -> None:
    if path is not None and path.exists() and not path.is_dir():
        fail(f"{option} {path}: is a file, expected a folder for the PNGs")


def _check_out_file(path: Optional[Path], option: str, suffix: str) -> None:
    if path is None:
        return
    if path.exists() and path.is_dir():
        fail(f"{option} {path}: is a folder, expected a {suffix} file path")
    if path.suffix.lower() != suffix:
        fail(f"{option} {path}: expected a file name ending in {suffix}")


@land_app.command("plan", epilog="Exit codes: 0 solved; 1 not solved or infeasible (one line says why); 2 bad input.")
def plan_cmd(
    scenario: Optional[Path] = typer.Option(None, "--scenario", help="Scenario TOML (default: the paper's Fig. 6 case)."),
    segments: Optional[int] = typer.Option(None, "--segments", help="N samples (default: the scenario's planner.segments)."),
    out_csv: Optional[Path] = typer.Option(None, "--out", help="Write the trajectory CSV (docs/planner.md: Trajectory CSV)."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Folder for side/top/input PNGs like the paper's figures."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object instead of the table."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Use the paper's randomised initial guesses from this seed."),
    starts: int = typer.Option(1, "--starts", help="With --seed: how many random guesses to try (best kept)."),
    flyable: bool = typer.Option(False, "--flyable", help="Plan what `land fly` flies: the scenario plus rotor, rate, jerk "
                                                          "and touchdown-approach limits (planner/flyable.py)."),
    polish: bool = typer.Option(False, "--polish", help="End with a polish stage: the regularisers off, warm from the plan "
                                                        "(docs/planner.md); the output says how far it moved t_f."),
):
    """The time-optimal landing plan (differential flatness, CasADi + IPOPT)."""
    sc = _plan_scenario_or_fail(scenario, segments, seed, starts, flyable, polish, out_csv, plot)
    result = _planned(sc, segments, seed, starts, polish, quiet=json_out)
    _show_plan(sc, result, out_csv, plot, json_out)


def _plan_scenario_or_fail(scenario, segments, seed, starts, flyable, polish, out_csv, plot):
    """land plan's options checked, and the scenario it plans (with the flight's limits if ``flyable``)."""
    if segments is not None and not 5 <= segments <= 2000:
        fail(f"--segments {segments}: expected a whole number from 5 to 2000")
    if not 1 <= starts <= 1000:
        fail(f"--starts {starts}: expected a whole number from 1 to 1000")
    if starts > 1 and seed is None:
        fail("--starts needs --seed: the default guess is deterministic")
    _check_out_file(out_csv, "--out", ".csv")
    _check_out_dir(plot, "--plot")
    sc = _load_scenario_or_fail(scenario)
    if flyable:
        from planner.flyable import flyable as make_flyable
        sc = make_flyable(sc)
    if polish and sc.planner.approach is not None:
        fail(f"--polish: {sc.source} has a touchdown approach{' (--flyable)' if flyable else ''}, planned in one solve "
             "without the staged solve's polish (docs/planner.md); expected "
             + ("--polish without --flyable" if flyable else "a scenario without [planner] approach_* keys"))
    return sc


def _planned(sc, segments, seed, starts, polish, quiet: bool):
    """The plan, with its progress on stderr unless ``quiet``."""
    from planner.api import plan
    if quiet:
        return plan(sc, segments, seed=seed, starts=starts, polish=polish)
    with err.status("planning...") as st:
        return plan(sc, segments, seed=seed, starts=starts, polish=polish, on_progress=lambda s: st.update(s))


def _show_plan(sc, result, out_csv, plot, json_out: bool) -> None:
    """The CSV and plots asked for, the table or the JSON; exit 1 when nothing or nothing valid was solved."""
    import json

    from planner.trajectory import write_csv
    if result.trajectory is None:   # refused before a solve (planner.staged.infeasibility_reason)
        if json_out:
            print(json.dumps({**result.summary(), "scenario": sc.name}, indent=2))
        fail(f"{sc.source}: {result.status}", 1)
    if out_csv is not None:
        write_csv(result.trajectory, out_csv)
    plots = []
    if plot is not None:
        from flightlog.plan_plots import write_plan_plots
        plots = write_plan_plots(result.trajectory, sc, plot)
    if json_out:
        print(json.dumps({**result.summary(), "scenario": sc.name}, indent=2))
    else:
        out.print(render.plan_table(sc, result))
        if out_csv is not None:
            out.print(f"trajectory: {out_csv}")
        for p in plots:
            out.print(f"plot: {p}")
    if not result.solved:
        err.print(f"error: {sc.source}: the solve failed ({result.status})", markup=False)
        raise typer.Exit(1)


@land_app.command("sweep", epilog="Exit codes: 0 every N solved; 1 some N not solved; 2 bad input.")
def sweep_cmd(
    scenario: Optional[Path] = typer.Option(None, "--scenario", help="Scenario TOML (default: paper-fig6)."),
    segments: str = typer.Option("20:300:20", "--segments", help="START:STOP:STEP values of N."),
    out_csv: Path = typer.Option(Path("out/sweep.csv"), "--out", help="CSV of the sweep."),
    plot: Optional[Path] = typer.Option(Path("out"), "--plot", help="Folder for sweep.png, like the paper's Fig. 5."),
):
    """The paper's Fig. 5: t_f and solve time against N."""
    from rich.table import Table

    from planner.sweep import parse_range, sweep, write_sweep_csv
    try:
        values = parse_range(segments)
    except ValueError as exc:
        fail(str(exc))
    _check_out_file(out_csv, "--out", ".csv")
    if plot is not None and plot.suffix.lower() == ".png":
        fail(f"--plot {plot}: expected a folder (sweep.png is written into it), as in land plan and land review")
    _check_out_dir(plot, "--plot")
    sc = _load_scenario_or_fail(scenario)
    with err.status("sweeping...") as st:
        rows = sweep(sc, values, on_progress=lambda s: st.update(f"solving {s}"))
    write_sweep_csv(rows, out_csv)
    if plot is not None:
        from flightlog.plan_plots import write_sweep_plot
        plot = write_sweep_plot(rows, plot / "sweep.png")
    t = Table(title=f"land sweep: {sc.name}")
    for col in ("N", "t_f [s]", "solve [s]", "iterations", "status"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(str(r.segments), f"{r.t_f_s:.4f}", f"{r.solve_time_s:.3f}", str(r.iterations), r.status)
    out.print(t)
    out.print(f"csv: {out_csv}" + (f", plot: {plot}" if plot is not None else ""))
    if any(r.status != "solved" for r in rows):
        raise typer.Exit(1)

# ==== end planner =============================================================================

# ==== vehicle and controller ==================================================================
@land_app.command("sim-vehicle", epilog="Exit codes: 0 stopped (Ctrl-C or --duration); 2 bad input.")
def sim_vehicle_cmd(mavlink: str = typer.Option("udpout:127.0.0.1:14540", "--mavlink",
                                                help="pymavlink connection string the vehicle speaks on "
                                                     "(PX4 SITL's offboard link by default)."),
                    scenario: Optional[Path] = typer.Option(None, "--scenario",
                                                            help="Scenario file (TOML): vehicle, deck motion, start "
                                                                 "(default: scenarios/lab-deck.toml)."),
                    flavour: str = typer.Option("px4", "--flavour", help="px4 (OFFBOARD) or ardupilot (GUIDED_NOGPS)."),
                    mass_scale: float = typer.Option(1.0, "--mass-scale",
                                                     help="True mass over the scenario's nominal mass (model error)."),
                    wind: str = typer.Option("0,0,0", "--wind", help="Steady wind in m/s, world ENU, as EAST,NORTH,UP.")):
    """Run the software vehicle (6-DOF physics, PX4-like inner loops, MAVLink 2 over UDP) until Ctrl-C."""
    import math
    import threading
    from sim.mavlink_vehicle import SimVehicleError, describe_run, run_cli_vehicle
    if flavour not in ("px4", "ardupilot"):
        fail(f"--flavour: found {flavour!r}, expected px4 or ardupilot", 2)
    if not (math.isfinite(mass_scale) and 0.2 <= mass_scale <= 5.0):
        fail(f"--mass-scale: found {mass_scale:g}, expected a factor from 0.2 to 5", 2)
    try:
        w = tuple(float(x) for x in wind.split(","))
        if len(w) != 3 or not all(math.isfinite(x) and abs(x) <= 30.0 for x in w):
            raise ValueError
    except ValueError:
        fail(f"--wind: found {wind!r}, expected three numbers EAST,NORTH,UP in m/s (each within 30)", 2)
    sc = None
    if scenario is not None:
        from planner.scenario import ScenarioError, load_scenario
        try:
            sc = load_scenario(scenario)
        except ScenarioError as exc:
            fail(str(exc), 2)
    import signal
    stop = threading.Event()
    started = lambda ep: out.print(describe_run(ep, mavlink), highlight=False)  # noqa: E731
    # Ctrl-C sets the stop flag the loop checks every step: a KeyboardInterrupt raised inside a
    # socket or numpy call could land anywhere (seen once under load: the process did not stop).
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    try:
        ep = run_cli_vehicle(mavlink, sc, flavour=flavour, mass_scale=mass_scale, wind_mps=w,
                             should_stop=stop.is_set, on_ready=started)
    except SimVehicleError as exc:
        fail(str(exc), 2)
    except KeyboardInterrupt:
        out.print("stopped (Ctrl-C)")
        return
    finally:
        signal.signal(signal.SIGINT, previous)
    out.print(("stopped (Ctrl-C) " if stop.is_set() else "stopped ") + f"after {ep.state.t_s:.1f} s simulated")
# ==== end vehicle and controller ==============================================================

# ==== rig =====================================================================================
_RIG_FILE_HELP = "Rig file (TOML): geometry, limits, node ids, bus; default rigs/lab-rig.toml."


def _rig_setup(rig_file: Optional[Path], interface: Optional[str], channel: Optional[str],
               bitrate: Optional[int]):
    """The rig file and the bus (command-line options override the file's [bus]); exits 2 on bad input."""
    from rig.config import RigConfigError, bus_settings, default_rig_path, load_rig
    try:
        cfg = load_rig(rig_file if rig_file is not None else default_rig_path())
        b = cfg.bus
        bus = bus_settings(interface if interface is not None else b.interface,
                           channel if channel is not None else b.channel,
                           bitrate if bitrate is not None else b.bitrate)
    except RigConfigError as exc:
        fail(str(exc), 2)
    return cfg, bus


def _rig_run(fn):
    """Run a rig action: user errors exit 2, failed runs and Ctrl-C exit 1 (the rig is quick-stopped).
    canopen's and python-can's own lines reach the terminal in words, prefixed ``rig:``."""
    from flightlog.liblog import route_library_logs, unroute_library_logs
    from rig.bus import RigBusError
    from rig.drive import DriveError
    from rig.limits import RigLimitError
    from rig.rig import RigError
    route = route_library_logs(lambda level, line: err.print(f"rig: {line}", markup=False, highlight=False))
    try:
        return fn()
    except RigLimitError as exc:
        fail(str(exc), 2)
    except (RigError, RigBusError, DriveError) as exc:
        fail(str(exc), 1)
    except KeyboardInterrupt:
        fail("interrupted (Ctrl-C): the rig was quick-stopped", 1)
    finally:
        unroute_library_logs(route)


_OPT_RIG = typer.Option(None, "--rig", help=_RIG_FILE_HELP)
_OPT_IFACE = typer.Option(None, "--interface", help="CAN interface: socketcan, pcan, slcan or virtual (default: the rig file's).")
_OPT_CHANNEL = typer.Option(None, "--channel", help="CAN channel, e.g. can0, PCAN_USBBUS1, /dev/ttyACM0 (default: the rig file's).")
_OPT_BITRATE = typer.Option(None, "--bitrate", help="CAN bit rate in bit/s (default: the rig file's).")
_OPT_DRY = typer.Option(False, "--dry-run", help="Drive the emulated rig on a virtual CAN bus inside this process.")


@rig_app.command("status", epilog=_RIG_EXITS)
def rig_status_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                   channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                   dry_run: bool = _OPT_DRY):
    """A table of each drive's state, position, homed flag and faults (read over SDO, nothing moves)."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_status
    statuses = _rig_run(lambda: rig_status(cfg, bus, dry_run))
    out.print(render.rig_status_table(statuses, f"{cfg.name}{' (dry run)' if dry_run else ''}"))


@rig_app.command("stop", epilog=_RIG_EXITS)
def rig_stop_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Quick-stop every drive (controlword over SDO), then show their states."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_stop
    statuses = _rig_run(lambda: rig_stop(cfg, bus, dry_run))
    out.print(render.rig_status_table(statuses, f"{cfg.name}: quick stop sent"))


@rig_app.command("home", epilog=_RIG_EXITS)
def rig_home_cmd(rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Home every drive with its configured method (heave first, then the servos)."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    from rig.app import rig_home
    statuses = _rig_run(lambda: rig_home(cfg, bus, dry_run))
    out.print(render.rig_status_table(statuses, f"{cfg.name}: homed"))


@rig_app.command("move", epilog=_RIG_EXITS)
def rig_move_cmd(heave: Optional[float] = typer.Option(None, "--heave", help="Heave target in m (default: the rig's neutral)."),
                 roll: Optional[float] = typer.Option(None, "--roll", help="Roll target in DEGREES (default 0)."),
                 pitch: Optional[float] = typer.Option(None, "--pitch", help="Pitch target in DEGREES (default 0)."),
                 scenario: Optional[Path] = typer.Option(None, "--scenario",
                                                         help="Play this scenario's platform motion as a streamed profile."),
                 duration: float = typer.Option(20.0, "--duration", help="With --scenario: seconds of motion to play."),
                 fade: float = typer.Option(1.0, "--fade", help="With --scenario: seconds of fade in and out from the neutral pose."),
                 home: bool = typer.Option(False, "--home",
                                           help="Home the rig first (needed in --dry-run: the emulated rig starts un-homed)."),
                 log_dir: Path = typer.Option(Path("logs"), "--log-dir",
                                              help="Folder for the run folder (commanded vs measured pose, CAN log)."),
                 rig_file: Optional[Path] = _OPT_RIG, interface: Optional[str] = _OPT_IFACE,
                 channel: Optional[str] = _OPT_CHANNEL, bitrate: Optional[int] = _OPT_BITRATE,
                 dry_run: bool = _OPT_DRY):
    """Move the deck to a pose (--heave M --roll DEG --pitch DEG) or play a scenario (--scenario FILE)."""
    cfg, bus = _rig_setup(rig_file, interface, channel, bitrate)
    job = _rig_move_job_or_fail(cfg, heave, roll, pitch, scenario, duration, fade)
    from rich.live import Live
    holder = {}
    with Live(get_renderable=render.rig_live(cfg, holder), refresh_per_second=4, console=out):
        rep = _rig_run(lambda: job(bus, dry_run=dry_run, home=home, log_dir=log_dir,
                                   on_rig=lambda r: holder.update(rig=r)))
    for line in render.rig_move_lines(rep):
        out.print(line)
    if not rep.completed:
        fail(f"rig stopped: {rep.stop_reason}", 1)


def _rig_move_job_or_fail(cfg, heave, roll, pitch, scenario, duration: float, fade: float):
    """rig move's options checked against the rig's limits; the move as ``job(bus, **run options)``."""
    import math

    from rig.app import move_pose, plan_scenario, play_scenario
    from rig.kinematics import DeckPose
    from rig.limits import RigLimitError, check_pose
    if scenario is not None:
        if any(v is not None for v in (heave, roll, pitch)):
            fail("--scenario: found together with --heave/--roll/--pitch, expected either a pose or a scenario", 2)
        if not (math.isfinite(duration) and 0.1 <= duration <= 3600.0):
            fail(f"--duration: found {duration:g}, expected seconds from 0.1 to 3600", 2)
        if not (math.isfinite(fade) and 0.0 <= fade <= duration / 2):
            fail(f"--fade: found {fade:g}, expected seconds from 0 to half the duration ({duration / 2:g})", 2)
        from planner.scenario import ScenarioError, load_scenario
        try:
            sc = load_scenario(scenario)
            plan_scenario(cfg, sc, duration, fade)
        except (ScenarioError, RigLimitError) as exc:
            fail(str(exc), 2)
        return lambda bus, **kw: play_scenario(cfg, bus, sc, duration, fade_s=fade, **kw)
    for k, v in {"--heave": heave, "--roll": roll, "--pitch": pitch}.items():
        if v is not None and not math.isfinite(v):
            fail(f"{k}: found {v}, expected a finite number", 2)
    pose = DeckPose(cfg.neutral_heave_m if heave is None else heave, math.radians(roll or 0.0), math.radians(pitch or 0.0))
    try:
        check_pose(cfg, pose)
    except RigLimitError as exc:
        fail(str(exc), 2)
    return lambda bus, **kw: move_pose(cfg, bus, pose, **kw)
# ==== end rig =================================================================================

# ==== mocap ===================================================================================

def _mocap_version(text: str) -> tuple[int, int]:
    if text not in ("3.0", "4.0", "4.1"):
        fail(f"--natnet-version {text!r}: expected 3.0, 4.0 or 4.1")
    return tuple(int(x) for x in text.split("."))


def _mocap_config(config_file: Optional[Path], server: Optional[str], port: Optional[int]):
    from dataclasses import replace

    from gcs.mocap import MocapConfig, MocapConfigError, load_mocap_config, mocap_config_from_dict
    try:
        cfg = load_mocap_config(config_file) if config_file else MocapConfig()
        over = {k: v for k, v in (("server_ip", server), ("command_port", port)) if v is not None}
        if over:
            mocap_config_from_dict(over, "the command line")  # same checks as a file's
            cfg = replace(cfg, **over)
    except MocapConfigError as exc:
        fail(str(exc))
    return cfg


@land_app.command("sim-mocap", epilog="Exit codes: 0 stopped (Ctrl-C or --duration); 1 the port could not be opened; 2 bad input.")
def sim_mocap_cmd(
    scenario: Path = typer.Option(..., "--scenario", help="Scenario TOML whose deck motion is streamed."),
    port: int = typer.Option(1510, "--port", help="Command port on 127.0.0.1 (0: any free port)."),
    natnet: str = typer.Option("4.1", "--natnet-version", help="NatNet version to speak: 3.0, 4.0 or 4.1."),
    rate_hz: float = typer.Option(120.0, "--frame-rate", help="Frames per second."),
    noise_mm: float = typer.Option(0.0, "--noise-mm", help="Position noise, standard deviation in mm."),
    noise_deg: float = typer.Option(0.0, "--noise-deg", help="Attitude noise, standard deviation in degrees."),
    duration_s: float = typer.Option(0.0, "--duration", help="Seconds to run (0: until Ctrl-C)."),
):
    """Emulate Motive: stream a scenario's deck ("deck", id 1) and a hovering vehicle ("vehicle", id 2) over NatNet."""
    import math

    from planner.scenario import ScenarioError, load_scenario
    from sim.natnet_server import EmulatorConfig, scenario_emulator, serve
    version = _mocap_version(natnet)
    if not rate_hz > 0:
        fail(f"--frame-rate {rate_hz:g}: expected frames per second > 0")
    if not 0 <= port <= 65535:
        fail(f"--port {port}: expected 0 to 65535")
    if duration_s < 0:
        fail(f"--duration {duration_s}: expected seconds >= 0")
    try:
        sc = load_scenario(scenario)
        cfg = EmulatorConfig(version=version, rate_hz=rate_hz, position_noise_m=noise_mm * 1e-3,
                             angle_noise_rad=math.radians(noise_deg))
    except ScenarioError as exc:
        fail(str(exc))
    except ValueError as exc:
        fail(f"emulator option: {exc}")
    emu = scenario_emulator(sc, cfg, command_port=port)
    try:
        emu.start()
    except OSError as exc:
        fail(f"cannot open 127.0.0.1:{port} ({exc.strerror or exc}); choose another --port", 1)
    out.print(f"NatNet {natnet} emulator on 127.0.0.1:{emu.command_port}, {rate_hz:g} Hz, scenario {sc.name}",
              highlight=False)
    status = lambda e: err.print(f"clients {len(e.clients)}, frames sent {e.frames_sent}, late {e.late_ticks}",  # noqa: E731
                                 highlight=False)
    try:
        serve(emu, duration_s or None, on_status=status)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()


@land_app.command("mocap-echo", epilog="Exit codes: 0 stopped (Ctrl-C or --duration); 1 no NatNet server answered; 2 bad input.")
def mocap_echo_cmd(
    server: Optional[str] = typer.Option(None, "--server", help="Motive's IPv4 address (default 127.0.0.1 or --config)."),
    port: Optional[int] = typer.Option(None, "--port", help="Motive's command port (default 1510 or --config)."),
    config_file: Optional[Path] = typer.Option(None, "--config", help="TOML file with a \\[mocap] table (axes, ports...)."),
    duration_s: float = typer.Option(0.0, "--duration", help="Seconds to run (0: until Ctrl-C)."),
    every_s: float = typer.Option(1.0, "--every", help="Seconds between tables."),
):
    """Connect to a NatNet server and print its rigid bodies in the world frame (ENU)."""
    from gcs.mocap import MocapError, echo
    cfg = _mocap_config(config_file, server, port)
    if duration_s < 0 or every_s <= 0:
        fail(f"--duration {duration_s} / --every {every_s}: expected seconds >= 0 / > 0")
    show = lambda snap, now: out.print(render.mocap_table(snap, now, f"{cfg.server_ip}:{cfg.command_port}"))  # noqa: E731
    try:
        echo(cfg, duration_s or None, every_s, show)
    except MocapError as exc:
        fail(str(exc), 1)
    except KeyboardInterrupt:
        pass


@land_app.command("mocap-estimate", epilog="Exit codes: 0 estimated; 1 no NatNet server answered, or not enough data; 2 bad input.")
def mocap_estimate_cmd(
    body: str = typer.Option("deck", "--body", help="Rigid body name whose motion is estimated."),
    window_s: float = typer.Option(8.0, "--window", help="Seconds of poses to record (two periods of the slowest motion)."),
    server: Optional[str] = typer.Option(None, "--server", help="Motive's IPv4 address."),
    port: Optional[int] = typer.Option(None, "--port", help="Motive's command port."),
    config_file: Optional[Path] = typer.Option(None, "--config", help="TOML file with a \\[mocap] table."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
):
    """Record a window of a rigid body's poses and estimate its motion (offset + sine terms per DOF)."""
    import json
    import math

    from gcs.mocap import MocapError, collect_and_estimate
    from gcs.motion_estimator import NotEnoughData, predict
    cfg = _mocap_config(config_file, server, port)
    if not window_s > 0:
        fail(f"--window {window_s}: expected seconds > 0")
    try:
        est, hist = collect_and_estimate(cfg, body, window_s)
    except MocapError as exc:
        fail(str(exc), 1)
    if isinstance(est, NotEnoughData):
        if json_out:
            out.print_json(json.dumps({"status": "not enough data", "reason": est.reason, "window_s": est.window_s,
                                       "needed_s": est.needed_s}))
        else:
            err.print(f"not enough data: {est.reason}", highlight=False)
        raise typer.Exit(1)
    pred = predict(est, est.t0_s + 1.0)
    rows = [(f.dof, f.offset, [(t.amplitude, t.omega_radps / (2 * math.pi), t.phase_rad) for t in f.terms],
             f.residual_rms) for f in est.fits]
    if json_out:
        out.print_json(json.dumps({"status": "estimated", "window_s": est.window_s, "samples": est.n_samples,
                                   "dofs": {d: {"offset": o, "terms": [{"amplitude": a, "frequency_hz": fr, "phase_rad": ph}
                                                                       for a, fr, ph in ts], "residual_rms": r}
                                            for d, o, ts, r in rows},
                                   "deck_height_in_1s_m": float(pred.position_m[2]),
                                   "deck_height_sigma_m": float(pred.sigma_position_m[2])}))
        return
    from rich.table import Table
    t = Table(title=f"{body}: {est.n_samples} poses over {est.window_s:.2f} s (m or rad; phase at the last sample)")
    for col in ("DOF", "offset", "amplitude", "frequency Hz", "phase rad", "residual rms"):
        t.add_column(col, justify="right")
    for d, o, ts, r in rows:
        for i, (a, fr, ph) in enumerate(ts or [(None, None, None)]):
            t.add_row(d if i == 0 else "", f"{o:.4f}" if i == 0 else "", "-" if a is None else f"{a:.4f}",
                      "-" if fr is None else f"{fr:.4f}", "-" if ph is None else f"{ph:.3f}", f"{r:.2e}" if i == 0 else "")
    out.print(t)
    out.print(f"deck height 1 s after the last pose: {pred.position_m[2]:.4f} m +- {pred.sigma_position_m[2] * 1e3:.2f} mm",
              highlight=False)

# ==== end mocap ===============================================================================

# ==== review ==================================================================================



@land_app.command("review", epilog="Exit codes: 0 reviewed; 2 bad input (not a run folder, or unreadable).")
def review_cmd(
    logdir: Path = typer.Argument(..., help="A run folder logs/<date>-<time>-<name>/ written by the recorder."),
    json_out: bool = typer.Option(False, "--json", help="Print the metrics as one JSON object."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write PNG plots and report.html into this folder."),
    case: Optional[int] = typer.Option(None, "--case", help="LOGDIR is a campaign's --out folder: review its case N "
                                                            "(its record; --plot: its trajectory's PNG)."),
) -> None:
    """Review a run: outcome, touchdown errors, tracking, setpoint timing, replans, mocap, failsafes.
    With --case N, a campaign case's record instead."""
    import json

    from flightlog.review import PlotDirError, RunFolderError, review_run

    if case is not None or (logdir / "results.jsonl").is_file():
        _review_case(logdir, case, json_out, plot)
        return
    try:
        rv = review_run(logdir, plot_dir=plot)
    except (RunFolderError, PlotDirError) as exc:
        fail(str(exc), 2)
    except OSError as exc:
        fail(f"{logdir}: cannot read ({exc.strerror or exc})", 2)
    for w in rv.warnings:
        err.print(f"warning: {w}", markup=False, highlight=False, soft_wrap=True)
    m = rv.metrics
    if json_out:
        print(json.dumps(m, indent=2, allow_nan=False))
        return
    out.print(render.review_table(m))
    for f in m.get("failsafes") or []:
        out.print(f"failsafe at t = {f['t_s']:.3f} s: {f['text']}", markup=False, highlight=False)
    if rv.report is not None:
        out.print(f"plots and report: {rv.report.parent} ({len(rv.plots)} PNG, {rv.report.name})",
                  markup=False, highlight=False)

def _review_case(out_dir: Path, case: Optional[int], json_out: bool, plot: Optional[Path]) -> None:
    """land review of one campaign case: its record as a table (or JSON), its trajectory's PNG with --plot."""
    import json

    from campaign.engine import CampaignRunError, case_record
    if case is None:
        fail(f"{out_dir}: is a campaign's folder (results.jsonl); expected --case N to review one of its cases")
    if case < 0:
        fail(f"--case {case}: expected a case number, 0 or more")
    _check_out_dir(plot, "--plot")
    try:
        record = case_record(out_dir, case)
    except CampaignRunError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{out_dir}: cannot read ({exc.strerror or exc})")
    png = None
    if plot is not None:
        png = _case_plot_or_fail(record, plot)
    if json_out:
        print(json.dumps(record, indent=2, allow_nan=False))
        return
    out.print(render.case_table(record))
    if png is not None:
        out.print(f"plot: {png}", markup=False, highlight=False)
    elif plot is not None:
        out.print(f"no plot: case {case} did not fly ({record.get('outcome')}), it has no trajectory",
                  markup=False, highlight=False)


def _case_plot_or_fail(record: dict, plot: Path):
    """The case's trajectory PNG in ``plot`` (None: the case has no trajectory)."""
    from campaign.report import write_case_plot
    try:
        return write_case_plot(record, plot)
    except OSError as exc:
        fail(f"--plot {plot}: cannot write ({exc.strerror or exc})")

# ==== end review ==============================================================================

# ==== identify ================================================================================
@land_app.command("identify", epilog="Exit codes: 0 identified; 1 the flight cannot identify, or the scenario "
                                      "cannot be written; 2 bad input.")
def identify_cmd(
    logdir: Path = typer.Argument(..., help="A flight's run folder (land fly, or a dry run) with its take-off and landing."),
    mass_kg: Optional[float] = typer.Option(None, "--mass-kg", help="The vehicle's weighed mass: the fit finds the thrust curve."),
    thrust_max_n: Optional[float] = typer.Option(None, "--thrust-max-n",
                                                 help="The collective thrust at full throttle (a thrust stand): "
                                                      "the fit finds the mass."),
    scenario: Optional[Path] = typer.Option(None, "--scenario", help="Scenario whose [vehicle] table is written with the result."),
    out_path: Optional[Path] = typer.Option(None, "--out", help="Write the scenario (with the identified vehicle) here."),
    json_out: bool = typer.Option(False, "--json", help="Print the fit as one JSON object."),
) -> None:
    """Identify the vehicle's thrust mapping from a flight: hover thrust, thrust curve, and the mass
    or the maximum thrust (give the other). Exit codes: 0 identified, 1 the flight cannot identify
    it, 2 bad input."""
    import json

    sc = _identify_scenario_or_fail(mass_kg, thrust_max_n, scenario, out_path)
    r = _identified_or_fail(logdir, mass_kg, thrust_max_n)
    if json_out:
        print(json.dumps(render.identify_dict(r), indent=2, allow_nan=False))
    else:
        for line in render.identify_lines(r, mass_given=mass_kg is not None, thrust_given=thrust_max_n is not None):
            out.print(line, markup=False, highlight=False)
    if out_path is not None:
        _write_identified_or_fail(scenario, sc, r.fit, out_path)


def _identify_scenario_or_fail(mass_kg, thrust_max_n, scenario, out_path):
    """land identify's options checked; the scenario its result is written into (None: not asked)."""
    import math
    for name, v in (("--mass-kg", mass_kg), ("--thrust-max-n", thrust_max_n)):
        if v is not None and not (math.isfinite(v) and v > 0):
            fail(f"{name} {v:g}: expected a positive number")
    if (mass_kg is None) == (thrust_max_n is None):
        fail("give exactly one of --mass-kg (a weighed vehicle) and --thrust-max-n (a thrust stand): "
             "a flight measures thrust per mass only")
    if out_path is not None and scenario is None:
        fail("--out writes a scenario: give the --scenario whose [vehicle] table it starts from")
    return _load_scenario_or_fail(scenario) if scenario is not None else None


def _identified_or_fail(logdir, mass_kg, thrust_max_n):
    from controller.identify import IdentifyError
    from flightlog.identify import identify_run
    from flightlog.reader import RunFolderError
    try:
        return identify_run(logdir, mass_kg=mass_kg, thrust_max_n=thrust_max_n)
    except (RunFolderError, FileNotFoundError) as exc:
        fail(str(exc))
    except IdentifyError as exc:
        fail(f"{logdir}: {exc}", 1)


def _write_identified_or_fail(scenario, sc, f, out_path) -> None:
    """The scenario with the identified vehicle, written only if land plan and land fly take it."""
    from planner.scenario import ScenarioError, load_scenario, with_vehicle_toml
    thrust_n = [sc.vehicle.thrust_min_n, f.thrust_max_n]
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        tmp.write_text(with_vehicle_toml(scenario.read_text(), mass_kg=f.mass_kg, thrust_n=thrust_n))
        load_scenario(tmp)      # a scenario land plan and land fly take, or nothing written
        tmp.replace(out_path)
    except ScenarioError as exc:
        tmp.unlink(missing_ok=True)
        fail(f"the identified vehicle does not make a scenario of {scenario}: {exc}", 1)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        fail(f"{out_path}: cannot write ({exc.strerror or exc})", 1)
    err.print(f"wrote {out_path} ([vehicle] mass_kg {f.mass_kg:.4g}, thrust_n [{thrust_n[0]:.4g}, {thrust_n[1]:.4g}])",
              markup=False, highlight=False)

# ==== end identify ============================================================================

# ==== campaign ================================================================================

@land_app.command("campaign", epilog="Exit codes: 0 every case recorded (landed or not: the summary says); "
                                      "2 bad input; 130 interrupted (--resume runs the rest).")
def campaign_cmd(
    spec_path: Path = typer.Argument(..., metavar="SPEC.toml", help="Campaign spec (docs/campaign.md; examples in campaigns/)."),
    count: Optional[int] = typer.Option(None, "--count", help="Run cases 0..N-1 (default: the spec's count)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Worker processes of the embedded cluster (default: the core "
                                                                  "count)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="A running Dask scheduler, e.g. tcp://HOST:8786, instead of "
                                                                      "the embedded cluster."),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="Folder for results.jsonl, summary.json, results.parquet/.csv, "
                                                               "the plots and report.html (default: out/campaign-<name>)."),
    resume: bool = typer.Option(False, "--resume", help="Skip the cases already in --out's results.jsonl."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
    spot_check: int = typer.Option(0, "--spot-check", metavar="K",
                                   help="Then fly cases 0..K-1 again as full `land fly --dry-run` runs (sockets, lockstep; "
                                        "~1 min each, one at a time): their outcome and touchdown beside the closed loop's."),
) -> None:
    """Many simulated landings (deck phase, mass, wind, mocap noise, ...) on Dask: the share within the aims."""
    import json

    spec = _campaign_spec_or_fail(spec_path, count, workers, scheduler)
    total = spec.count if count is None else count
    _spot_check_or_fail(spot_check, total)
    out_dir = out_dir or Path("out") / f"campaign-{spec.name}"
    s = _campaign_run_or_fail(spec, out_dir, total, workers, scheduler, resume, quiet=json_out,
                              spot_checks=spot_check).summary
    if json_out:
        print(json.dumps(s, indent=2, allow_nan=False))
    else:
        out.print(render.campaign_table(s))
        for line in render.campaign_lines(s, out_dir):
            out.print(line, markup=False, highlight=False)


def _campaign_spec_or_fail(spec_path, count, workers, scheduler):
    """land campaign's options checked, and its spec."""
    from campaign.spec import MAX_COUNT, CampaignError, load_campaign
    if count is not None and not 1 <= count <= MAX_COUNT:
        fail(f"--count {count}: expected a whole number of cases from 1 to {MAX_COUNT}")
    if workers is not None and not 1 <= workers <= 1024:
        fail(f"--workers {workers}: expected a whole number from 1 to 1024")
    if workers is not None and scheduler is not None:
        fail("--workers is for the embedded cluster: a --scheduler's cluster has the workers it has")
    if scheduler is not None and "://" not in scheduler:
        fail(f"--scheduler {scheduler}: expected an address such as tcp://HOST:8786")
    try:
        return load_campaign(spec_path)
    except CampaignError as exc:
        fail(str(exc))


def _spot_check_or_fail(k: int, total: int) -> None:
    from campaign.spot_check import MAX_SPOT_CHECKS
    if not 0 <= k <= min(MAX_SPOT_CHECKS, total):
        fail(f"--spot-check {k}: expected a whole number of cases from 0 to {min(MAX_SPOT_CHECKS, total)} "
             f"(the first K of the campaign's {total}, at most {MAX_SPOT_CHECKS})")


def _campaign_run_or_fail(spec, out_dir: Path, total: int, workers, scheduler, resume: bool, quiet: bool,
                          spot_checks: int = 0):
    """The campaign run. Unless ``quiet`` (--json: stdout is the summary alone), on stderr: on a terminal
    a progress bar with the rate and the time left, and each case not within the aims above it; else one
    line per finished case with the same figures."""
    import os
    import time

    from campaign.engine import CampaignRunError, run_campaign
    bar = render.campaign_progress(err) if not quiet and err.is_terminal else None
    state = {"t0": time.perf_counter()}

    def start(todo):
        state["t0"] = time.perf_counter()      # the rate from the first case submitted, not the cluster's start
        if bar is not None:
            bar.start()
            state["task"] = bar.add_task("cases", total=todo, rate="", left="")

    def progress(row, finished, todo):
        if quiet:
            return
        rate = finished / max(1e-9, time.perf_counter() - state["t0"]) * 60.0
        left = render.duration((todo - finished) / rate * 60.0) if rate > 0 else "-"
        line = f"case {row['case']}: {row['outcome']}{' (' + row['detail'] + ')' if row.get('detail') else ''}"
        if bar is None:
            err.print(f"{line}  [{finished}/{todo}, {rate:.1f} cases/min, {left} left]", markup=False, highlight=False)
            return
        if row["outcome"] != "landed":
            bar.console.print(line, markup=False, highlight=False)
        bar.update(state["task"], completed=finished, rate=f"{rate:.1f} cases/min", left=f"{left} left")

    def spot(rec, finished, todo):
        if bar is not None:
            bar.stop()
        if not quiet:
            err.print(f"spot check {finished}/{todo}: case {rec['case']} as a dry run: {rec['dry_run_outcome']}"
                      f"{' (' + rec['dry_run_detail'] + ')' if rec.get('dry_run_detail') else ''}, "
                      f"{rec['dry_run_wall_s']:.0f} s", markup=False, highlight=False)

    try:
        return run_campaign(spec, out_dir, count=total, workers=workers or os.cpu_count(), scheduler=scheduler,
                            resume=resume, on_row=progress, on_start=start, spot_checks=spot_checks,
                            on_spot_check=spot)
    except CampaignRunError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        fail(f"interrupted: the finished cases are in {out_dir / 'results.jsonl'}; --resume runs the rest", 130)
    finally:
        if bar is not None:
            bar.stop()

# ==== end campaign ============================================================================

# ==== fly =====================================================================================

def _live_view_or_fail(host: str, port: int):
    """The Foxglove live view of ``land fly --foxglove``, or one line and exit 2."""
    if not 0 <= port <= 65535:
        fail(f"--foxglove-port {port}: expected 0-65535")
    from flightlog.live import LiveView, LiveViewError
    try:
        view = LiveView(host, port)
    except LiveViewError as exc:
        fail(str(exc))
    err.print(f"live view: open Foxglove on {view.url}", markup=False, highlight=False)
    return view


def _fly_endpoints_or_fail(mavlink, natnet, local_ip, rig, no_rig, signing_key, baud):
    """A real flight's endpoints from its options, or one line on what is wrong."""
    from gcs.fly import FlyEndpoints
    if not mavlink or not natnet:
        fail("a real flight needs --mavlink URL and --natnet HOST (or use --dry-run)")
    from gcs.link import LinkError, load_signing_key
    key = None
    if signing_key is not None:
        try:
            key = load_signing_key(signing_key)
        except LinkError as exc:
            fail(str(exc))
    host, _, port = natnet.partition(":")
    if port and not port.isdigit():
        fail(f"--natnet {natnet}: expected HOST or HOST:PORT with a numeric port")
    rig_cfg = bus = None
    if not no_rig:
        from rig.config import RigConfigError, default_rig_path, load_rig
        try:
            rig_cfg = load_rig(rig or default_rig_path())
        except RigConfigError as exc:
            fail(str(exc))
        bus = rig_cfg.bus
    return FlyEndpoints(mavlink, (host, int(port or 1510)), local_ip, rig_cfg, bus, key, baud)


@land_app.command("fly", epilog="Exit codes: 0 landed; 1 refused in preflight, or not landed (a failsafe ended it); 2 bad input.")
def fly_cmd(
    scenario: Optional[Path] = typer.Option(None, "--scenario", help="Scenario TOML (default: lab-deck)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Fly the software vehicle, NatNet emulator and emulated rig "
                                                          "(separate processes on 127.0.0.1)."),
    log_dir: Path = typer.Option(Path("logs"), "--log-dir", help="The run's log folder is made inside this folder."),
    mavlink: Optional[str] = typer.Option(None, "--mavlink",
                                          help="pymavlink URL of the vehicle, e.g. udpin:0.0.0.0:14550 or /dev/ttyACM0."),
    baud: int = typer.Option(921600, "--baud", help="Serial baud rate."),
    natnet: Optional[str] = typer.Option(None, "--natnet", help="Motive's address HOST[:COMMAND_PORT] (default port 1510)."),
    local_ip: str = typer.Option("0.0.0.0", "--local-ip", help="This computer's address on the mocap network."),
    rig: Optional[Path] = typer.Option(None, "--rig", help="Rig file (default rigs/lab-rig.toml); --no-rig for a fixed deck."),
    no_rig: bool = typer.Option(False, "--no-rig", help="The deck does not move (no rig to drive)."),
    signing_key: Optional[Path] = typer.Option(None, "--signing-key", help="MAVLink 2 signing key file (32 bytes or 64 hex)."),
    dashboard: bool = typer.Option(True, "--dashboard/--no-dashboard", help="Live dashboard while flying."),
    rate: float = typer.Option(1.0, "--rate", help="--dry-run: the simulated clock runs at most this many times real time "
                                                   "(0: as fast as the CPU allows)."),
    free_running: bool = typer.Option(False, "--free-running", help="--dry-run: every process on the host's clock in real time "
                                                                    "(to measure the loop's own timing), "
                                                                    "instead of one lockstep clock."),
    foxglove: bool = typer.Option(False, "--foxglove", help="Serve the run's topics live to Foxglove (WebSocket)."),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", help="--foxglove: the port (0: any free one)."),
    foxglove_host: str = typer.Option("127.0.0.1", "--foxglove-host", help="--foxglove: the address to serve on."),
) -> None:
    """Fly one landing: preflight, take-off, plan, execute with replans, touchdown, disarm; then review.

    A dry run runs every process on one simulated clock in lockstep (as PX4 SITL does): a slow or
    stalled host changes the wall time it takes, never the flight."""
    sc, files = _fly_scenario_or_fail(scenario, log_dir, rate, dry_run, free_running)
    if dry_run and (mavlink or natnet or rig):
        fail("--dry-run starts its own vehicle, mocap and rig: drop --mavlink, --natnet and --rig")
    ep = None if dry_run else _fly_endpoints_or_fail(mavlink, natnet, local_ip, rig, no_rig, signing_key, baud)
    view = _live_view_or_fail(foxglove_host, foxglove_port) if foxglove else None
    report, truth = _flown_or_fail(sc, ep, log_dir, files, None if free_running else rate, view,
                                   dashboard and out.is_terminal)
    for line in render.fly_result_lines(report, truth):
        out.print(line, markup=False, highlight=False)
    out.print(_reviewed(report.run_dir), markup=False, highlight=False)
    if report.outcome != "landed":
        raise typer.Exit(1)


def _fly_scenario_or_fail(scenario, log_dir: Path, rate: float, dry_run: bool, free_running: bool):
    """land fly's options checked; the scenario (lab-deck by default) and the files the run keeps."""
    from planner.scenario import scenarios_dir
    scenario = scenario or scenarios_dir() / "lab-deck.toml"
    sc = _load_scenario_or_fail(scenario)
    if log_dir.exists() and not log_dir.is_dir():
        fail(f"--log-dir {log_dir}: is a file, expected a folder")
    if not (rate >= 0.0 and math.isfinite(rate)):
        fail(f"--rate {rate:g}: expected a finite number >= 0 (1: real time, 0: as fast as possible)")
    if not dry_run and (free_running or rate != 1.0):
        fail("--rate and --free-running are for --dry-run: a real flight runs on the host's clock")
    return sc, {"scenario.toml": Path(scenario).read_text()}


def _flown_or_fail(sc, ep, log_dir: Path, files: dict, clock_rate, view, dashboard: bool):
    """The flight (a dry run without endpoints ``ep``) with the live dashboard if asked: (report,
    the software vehicle's truth or None); a preflight refusal exits 1."""
    from gcs.flight import FlightSettings
    from gcs.fly import FlyError, dry_run as run_dry, fly
    live = None
    if dashboard:
        from rich.live import Live
        from gcs.flight import FlightStatus
        live = Live(render.dashboard(FlightStatus()), console=out, refresh_per_second=4)
    on_wait = (lambda fl: live.update(render.dashboard(fl.status))) if live is not None else None
    settings = FlightSettings()
    try:
        if live is not None:
            live.start()
        if ep is None:
            return run_dry(sc, log_dir=log_dir, settings=settings, on_wait=on_wait, files=files,
                           clock_rate=clock_rate, live=view)
        return fly(sc, ep, log_dir=log_dir, settings=settings, on_wait=on_wait, files=files, live=view), None
    except FlyError as exc:
        if live is not None:
            live.stop()
        fail(str(exc), 1)
    finally:
        if live is not None:
            live.stop()
        if view is not None:
            view.close()


def _reviewed(run_dir: Path) -> str:
    """Review a finished flight into its plots folder; the line saying where (or why the review failed)."""
    plots = run_dir / "plots"
    try:
        from flightlog.review import review_run
        review_run(run_dir, plot_dir=plots)
        return f"log: {run_dir}; plots and report: {plots}"
    except Exception as exc:  # noqa: BLE001 - the flight is over; say why the review failed
        return f"log: {run_dir} (review failed: {exc})"

# ==== end fly =================================================================================


def main() -> None:  # pragma: no cover - entry for `python cli.py`
    land_app()


if __name__ == "__main__":  # pragma: no cover
    main()
