"""Command line: parses arguments, calls the pipeline or the operations API, prints.

Start-up imports only the standard library: every command imports what it needs when it
runs, so ``missionplan --help`` stays fast. Nothing imports this module.

One short function per command and the parser that names them; the argument types and the
flags several commands share are in :mod:`missionplan.cliargs`.

Exit codes: 0 ok, 1 internal bug, 2 usage or input error, 3 planning infeasible,
4 vehicle or link failure, 5 recording failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import InputError, MissionPlanError

from .cliargs import (PROG, Parser, add_airspace_flags, add_flight_flags, add_link_flags, add_log_flags,
                      add_terrain_flags, add_type_flag, count, positive, seed, sysid)
from .cliargs import err as _err, info as _info
from .cliflight import interrupted_flight, interrupted_upload, on_flight_interrupt
from .cliflight import print_results as _print_results
from .cliwatch import add_watch_flags, print_watch, watch_options

EXIT_CODES = """exit codes:
  0    ok
  1    internal error (a bug: run with --debug for the traceback)
  2    usage or input error (bad argument, file, row or key)
  3    planning infeasible (e.g. fewer targets than vehicles)
  4    vehicle or link failure (some vehicle failed; the others carried on)
  5    recording failure (the MCAP log could not be written)
  130  interrupted (Ctrl-C)

guarantees: a log never replaces an input of the run or a file that is not a missionplan
log; no output replaces an input, or (without --force) a file missionplan did not write; a
silent or failing vehicle fails alone; a failed upload is never reported as success."""


CONN_FORMS = ("udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, or a serial port (telemetry radio, USB): "
              "/dev/ttyUSB0, /dev/ttyUSB0,57600 or serial:/dev/ttyUSB0:57600 (57600 baud by default)")


# --------------------------------------------------------------------------- checks and helpers


def _check_out_dir(path: str) -> None:
    from .files import check_writable_dir

    check_writable_dir(path, "--out")


def _check_out_file(path: str) -> None:
    from .files import check_writable_file

    check_writable_file(path, "--out")


def _log_path(args, kind: str, inputs=()) -> Path | None:
    """The MCAP log this run will write (None with --no-log), checked before any work: it
    never replaces an input of the run nor a file that is not a missionplan log."""
    if getattr(args, "no_log", False):
        return None
    from .log.writer import Recorder, check_log_path

    path = Path(args.log) if getattr(args, "log", None) else Recorder.default_path("logs", kind)
    check_log_path(path, [p for p in inputs if p])
    return path


def _command_line(args) -> list[str]:
    return [PROG] + list(args.argv)


def _say_log(path) -> None:
    if path is not None:
        _info(f"log: {path}")


def _targets_path(args) -> str:
    if args.targets:
        return args.targets
    raise InputError("plan: give --targets CSV (the bundled demo targets: missionplan demo-targets "
                     "--out geo.csv, then --targets geo.csv; the whole demo: missionplan demo)")


def _link_options(args):
    from .operations import LinkOptions

    key = None
    if getattr(args, "signing_key", None):
        from .vehicles.link import load_signing_key

        key = load_signing_key(args.signing_key)
    return LinkOptions(signing_key=key, heartbeat_timeout_s=getattr(args, "heartbeat_timeout_s", 10.0))


def _failed(results, what: str) -> int:
    """The one error line for a run where some vehicles failed; exit code 4."""
    bad = [r for r in results if not r.ok]
    first = bad[0].error or ""
    _err(f"{what} failed for {len(bad)} of {len(results)} vehicle(s): {', '.join(r.vehicle for r in bad)}"
         f" (first: {first})")
    return 4


def _progress(args):
    """Per-vehicle progress lines with -v, else None: ``uav1 sysid 1: ...`` (``a1 north:1: ...``
    on a labelled link), as the operations report by vehicle of the run."""
    if not args.verbose:
        return None
    return lambda vehicle, text: _info(f"  {vehicle.label}: {text}")


def _upload_and_report(gs, missions, silent) -> int:
    from .vehicles.upload import UploadInterrupted

    _info(f"uploading {len(missions)} mission(s)")
    try:
        results = gs.upload(missions, failed=silent)
    except UploadInterrupted as exc:
        return interrupted_upload(exc)
    return 0 if _print_results(results) else _failed(results, "upload")


# --------------------------------------------------------------------------- a plan's process


def _fresh_process() -> bool:
    """This process is the command itself (``missionplan plan ...``), not a program that called
    ``main`` (tests, scripts): nothing numeric imported yet, no other thread."""
    import threading

    return "numpy" not in sys.modules and threading.active_count() == 1




def _start_plan_process(picture: bool):
    """In a fresh process: thread pools sized to the idle cores and the picture process forked
    (before numpy: it imports matplotlib while the plan is computed). Returns (fresh, the picture
    worker or None: draw in this process)."""
    if not _fresh_process():
        return False, None
    from .imports import limit_threads

    limit_threads()
    worker = None
    if picture:
        from .planning.plot import PictureWorker

        worker = PictureWorker.start()
    return True, worker


# --------------------------------------------------------------------------- commands


def cmd_plan(args) -> int:
    fresh, worker = _start_plan_process(picture=not args.no_picture)
    try:
        return _plan_command(args, worker, lean=fresh)
    finally:
        if worker is not None:
            worker.close()


def _plan_command(args, worker, *, lean: bool = False) -> int:
    # every argument is checked before the first expensive step
    targets_path = _targets_path(args)
    _check_out_dir(args.out)
    log_path = _log_path(args, "plan", inputs=[targets_path, args.fleet, args.signing_key, args.airspace])
    link_options = _link_options(args)
    if args.upload:
        from .run import check_connection_string

        check_connection_string(args.upload, "--upload")
    from .console import StageProgress
    from .operations import GroundStation, MissionPolicy, Run, terrain_source
    from .planning.fleet import default_fleet, read_fleet
    from .planning.pipeline import check_outputs, plan, summary_lines
    from .planning.targets import read_targets

    targets = read_targets(targets_path)
    fleet = read_fleet(args.fleet) if args.fleet else default_fleet()
    check_outputs(args.out, [v.name for v in fleet.vehicles], picture=not args.no_picture,
                  inputs=[targets_path, args.fleet, args.signing_key, args.airspace, args.terrain], force=args.force)
    airspace = _read_airspace(args)
    dem = terrain_source(args.terrain) if args.terrain else None          # the DEM's heights
    if lean:
        from .imports import lean_plan_imports

        lean_plan_imports()
    stages = StageProgress.for_terminal()
    try:
        result = plan(targets, fleet, seed=args.seed, clusters=args.clusters, matcher=args.matcher,
                      workers=args.workers, objective=args.objective, dask=args.dask, progress=stages,
                      airspace=airspace, terrain=dem.dem if dem is not None else None, hold_s=args.hold_s)
    finally:
        if stages is not None:
            stages.done()
    render = worker.draw(result) if worker is not None and not args.no_picture else None
    dep = result.deployment
    policy = MissionPolicy(autopilot=args.autopilot, hold_s=args.hold_s, altitude_frame=args.altitude_frame,
                           terrain=dem)
    # with --upload the profile may come from the vehicles' HEARTBEAT: asked first (all at once),
    # so that the exported files are exactly the missions that get uploaded
    run = Run.connect([args.upload], dep, policy=policy) if args.upload else Run.of(dep, policy=policy)
    gs = GroundStation(run, options=link_options, progress=_progress(args))
    try:
        missions, silent = gs.missions_for(dep)
        written = gs.write_plan(result, args.out, missions=missions, picture=not args.no_picture,
                                render=render)
        for line in summary_lines(result):
            _info(line)
        _info(f"wrote {len(written)} files to {args.out}/ (plan.json, plan.geojson"
              f"{', plan.png' if not args.no_picture else ''}, per-vehicle .waypoints and .plan)")
        if log_path is not None:
            gs.open_log(log_path, _command_line(args))
            gs.record_plan(result)
        return _upload_and_report(gs, missions, silent) if args.upload else 0
    finally:
        gs.close()
        _say_log(gs.log_path)


def _read_airspace(args):
    """``--airspace FILE`` (GeoJSON or QGroundControl .plan) read and checked, or None."""
    if not getattr(args, "airspace", None):
        return None
    from .planning.airspace import read_airspace

    return read_airspace(args.airspace, margin_m=getattr(args, "margin_m", None))


def cmd_demo_targets(args) -> int:
    from .demo import write_demo_targets

    _check_out_file(args.out)
    from .files import check_replaceable

    check_replaceable(args.out, "--out", ("targets-csv",), force=args.force)
    n = write_demo_targets(args.out, seed=args.seed)
    _info(f"wrote {n} demo targets to {args.out}")
    return 0


def cmd_demo_terrain(args) -> int:
    from .demo import demo_terrain

    demo_terrain("", args.out, force=args.force, say=_info, file=True)
    return 0


def _read_plan(args):
    from .planning.planfile import read_plan

    return read_plan(args.plan)


def cmd_upload(args) -> int:
    from .operations import GroundStation, MissionPolicy, Run, parse_connections, plan_terrain

    log_path = _log_path(args, "upload", inputs=[args.plan, args.signing_key])
    options = _link_options(args)
    plan, dep = _read_plan(args)
    connections = parse_connections(args.connect, dep)
    policy = MissionPolicy.from_plan(plan, autopilot=args.autopilot, hold_s=args.hold_s,
                                     altitude_frame=args.altitude_frame,
                                     terrain=plan_terrain(plan, args.terrain, where=args.plan))
    gs = GroundStation(Run.of(dep, connections, policy=policy), options=options, progress=_progress(args),
                       log=log_path, command_line=_command_line(args))
    try:
        if log_path is not None:
            gs.record_plan_document(plan)
        missions, silent = gs.missions_for(dep)
        return _upload_and_report(gs, missions, silent)
    finally:
        gs.close()
        _say_log(gs.log_path)


def cmd_download(args) -> int:
    from .operations import download
    from .run import check_connection_string

    check_connection_string(args.connect)
    if args.out:
        from .files import check_replaceable

        _check_out_file(args.out)
        if args.type != "mission":
            raise InputError(f"--out writes a mission (WPL 110); a {args.type} is printed (leave out --out)")
        check_replaceable(args.out, "--out", ("wpl",), inputs=[args.signing_key], force=args.force)
    got = download(args.connect, args.sysid, options=_link_options(args), mission_type=_mission_type(args))
    if args.type != "mission":
        from .vehicles.fence import describe_fence_item

        if not got.items:
            _info(f"sysid {args.sysid} ({got.autopilot}) has no {args.type} items")
        for it in got.items:
            _info(describe_fence_item(it))
        return 0
    if not args.out:
        from .vehicles.mission import YAW_PARAM4_COMMANDS, describe_item

        if not got.items:
            _info(f"sysid {args.sysid} ({got.autopilot}) has no mission items")
        for it in got.items:
            _info(describe_item(it) + (f" yaw {it.param4:g} deg"
                                       if got.autopilot == "px4" and it.command in YAW_PARAM4_COMMANDS else ""))
        return 0
    from .files import write_atomic
    from .vehicles.missionfiles import to_wpl

    mission = got.as_mission()
    write_atomic(args.out, to_wpl(mission))
    _info(f"downloaded {len(got.items)} items from sysid {args.sysid} ({mission.autopilot}) to {args.out}")
    return 0


def cmd_clear(args) -> int:
    from .operations import clear
    from .run import check_connection_string

    check_connection_string(args.connect)
    clear(args.connect, args.sysid, options=_link_options(args), mission_type=_mission_type(args))
    _info(f"cleared the {args.type} of sysid {args.sysid}")
    return 0


def _mission_type(args) -> int:
    from .vehicles.fence import MISSION_TYPES

    return MISSION_TYPES[args.type]


def _parse_latlon(text: str, what: str) -> tuple[float, float]:
    import math

    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise InputError(f"{what} {text!r}: expected LAT,LON in degrees (e.g. 33.659,-117.8495)") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise InputError(f"{what} {text!r}: latitude must be in -90..90 and longitude in -180..180")
    return lat, lon


def cmd_sim(args) -> int:
    from sitl.fleet import main as sim_main

    kw = {}
    if args.home and args.plan:
        raise InputError("sim: give --home or --plan, not both")
    if args.terrain:
        from .planning.terrain import open_dem

        kw["terrain"] = open_dem(args.terrain).height_amsl_m
    if args.home:
        kw["home"] = _parse_latlon(args.home, "--home")
    elif args.plan:
        # the plan's vehicles, at the plan's home, in the profiles their missions are built for
        from .operations import MissionPolicy

        plan, dep = _read_plan(args)
        poses = list(dep.poses)
        if args.vehicles is not None and args.vehicles > len(poses):
            raise InputError(f"sim --plan {args.plan}: --vehicles {args.vehicles}, but the plan has "
                             f"{len(poses)} vehicle{'' if len(poses) == 1 else 's'}")
        poses = poses[:args.vehicles]     # the first N of the plan's vehicles (default: all)
        sysids = [p.sysid for p in poses]
        if len(set(sysids)) != len(sysids):
            raise InputError(f"sim --plan {args.plan}: the plan's sysids repeat across links; run one "
                             "sim per link")
        policy = MissionPolicy.from_plan(plan)
        legs = [dep.transit.for_vehicle(p.name) if dep.transit is not None else None for p in poses]
        kw.update(home=(dep.home_lat_deg, dep.home_lon_deg), home_alt_m=float(dep.origin.alt_m),
                  sysids=sysids, autopilots=[policy.profile_for(p) or args.autopilot for p in poses],
                  pads=None if None in legs else [(v.pad_lat_deg, v.pad_lon_deg) for v in legs])
        which = (f"{len(poses)} vehicle(s)" if len(poses) == len(dep.poses)
                 else f"the first {len(poses)} of the {len(dep.poses)} vehicles")
        _info(f"{which} of {args.plan} ({', '.join(p.name for p in poses)}) at its home "
              f"{dep.home_lat_deg:.7f},{dep.home_lon_deg:.7f}")
    return sim_main(vehicles=args.vehicles or 4, port=args.port, autopilot=args.autopilot, gcs=args.gcs,
                    speedup=args.speedup, telemetry_period_scale=args.telemetry_scale, **kw)


def cmd_replay(args) -> int:
    from . import replay
    from .log.reader import read_log

    # every option applies to the mode it belongs to, or is refused, before any work
    if args.speed is not None and not args.to:
        raise InputError("--speed applies only to --to (the time scale of the re-sent frames)")
    if (args.log or args.no_log) and not args.reupload:
        raise InputError("--log and --no-log apply only to --reupload (the other modes write no log)")
    if args.to:
        from .run import check_connection_string

        check_connection_string(args.to, "--to")
    if args.reupload and args.log and not args.no_log:
        from .log.writer import check_log_path

        check_log_path(args.log, [args.log_file])     # the log being read is an input
    log = read_log(args.log_file)
    vehicle = replay.check_vehicle(log, args.vehicle)     # a sysid, LINK:SYSID or a vehicle name
    if args.export:
        paths = replay.export(args.log_file, args.export, vehicle=vehicle, log=log)
        who = (None if vehicle is None else f"sysid {vehicle.sysid}" if vehicle.link is None
               else str(vehicle))
        only = (f" ({who} only; plan.json is the whole fleet's and was not written)"
                if who is not None else "")
        _info(f"exported {len(paths)} files to {args.export}/{only}")
    elif args.to:
        n = replay.send_to(args.log_file, args.to, speed=args.speed or 1.0, vehicle=vehicle,
                           log=log)
        _info(f"sent {n} recorded frames to {args.to}")
    elif args.reupload:
        from .log.writer import Recorder

        sysids = [vehicle] if vehicle is not None else None
        conns = replay.reupload_connections(log, args.reupload, sysids)
        # nothing to upload, a vehicle without a link, or one sysid from two links for one
        # --reupload link: say so first
        replay.reupload_missions(log, conns, sysids)
        path = None
        if not args.no_log:
            path = Path(args.log) if args.log else Recorder.default_path("logs", "reupload")
        try:
            results = replay.reupload(args.log_file, conns, log=log, sysids=sysids, record_to=path,
                                      command_line=_command_line(args))
        finally:
            _say_log(path)
        return 0 if _print_results(results) else _failed(results, "re-upload")
    elif args.messages:
        for line in replay.messages(args.log_file, vehicle=vehicle, log=log):
            _info(line)
    else:
        _info(replay.summary(args.log_file, vehicle=vehicle, log=log))
    return 0


def _flight_settings(args):
    from .vehicles.flight import FlightSettings

    from .operations import SITL_LINK_TIMEOUT_S

    kw = {"timeout_s": args.timeout_s}
    if getattr(args, "ready_timeout_s", None) is not None:
        kw["ready_timeout_s"] = args.ready_timeout_s
    if getattr(args, "link_timeout_s", None) is not None:
        kw["link_timeout_s"] = args.link_timeout_s
    elif getattr(args, "sitl", None):
        kw["link_timeout_s"] = SITL_LINK_TIMEOUT_S
    if getattr(args, "ignore_home", False):
        kw["home_tolerance_m"] = None
    elif getattr(args, "home_tolerance_m", None) is not None:
        kw["home_tolerance_m"] = args.home_tolerance_m
    return FlightSettings(**kw)


def _fly_and_report(args, dep, *, policy, options, mode: str, log_path, record, connections=None,
                    watch=None) -> int:
    """Fly ``dep`` through the façade, on --connect vehicles, our simulated fleet ('sim') or SITL
    ('sitl'), recording to ``log_path`` (``record(station)`` first puts the plan there); print
    the arrival table."""
    from .console import VehicleProgress
    from .operations import GroundStation, Run
    from .vehicles.flightreport import arrival_table, format_flight
    from .vehicles.returning import FlightInterrupted
    from .vehicles.upload import UploadInterrupted

    if mode == "sitl":
        policy = policy.forcing(args.sitl)
    # a simulated fleet gives every vehicle a link of its own, connected once it has started
    run = Run.of(dep, connections, policy=policy) if mode == "connect" else Run.one_link_each(dep, policy=policy)
    live = VehicleProgress(run.vehicles) if not args.verbose else None
    settings = _flight_settings(args)

    def uploaded(rep) -> None:
        if live is not None and live.tty:
            live.finish()
        _print_results(rep.results)
        _info(f"flying {sum(r.ok for r in rep.results)} vehicle(s)")

    gs = GroundStation(run, options=options, progress=_progress(args) or live, log=log_path,
                       command_line=_command_line(args), on_interrupt=on_flight_interrupt(args, live))
    try:
        if gs.log_path is not None:
            record(gs)
        if mode == "connect":
            report = gs.upload_and_fly(dep, settings, on_uploaded=uploaded, watch=watch)
        else:
            sitl = {}
            if mode == "sitl":
                sitl = dict(sitl=args.sitl, binary=args.sitl_bin,
                            run_dir=gs.log_path.with_suffix("") if gs.log_path is not None else None)
            # --sitl px4 without --speedup: the bridge's default for PX4 (None); --sim: 20
            speedup = args.speedup if args.speedup is not None or mode == "sitl" else 20.0
            report = gs.fly_simulated(dep, settings, speedup=speedup, say=_info, on_uploaded=uploaded,
                                      watch=watch, **sitl)
        if live is not None:
            live.finish()
        for r in report.flights:
            if not r.ok:
                _info(format_flight(r))
        _info("")
        _info(arrival_table(report.missions, report.uploads, report.flights))
        for line in report.terrain_lines(dep) + report.watch_lines():
            _info("  " + line)
        watched = print_watch(report.watch)
        if not all(r.ok for r in report.uploads):
            return _failed(report.uploads, "upload")
        if not all(r.ok for r in report.flights):
            return _failed(report.flights, "flight")
        return 0 if watched else 4
    except UploadInterrupted as exc:
        return interrupted_upload(exc)
    except FlightInterrupted as exc:
        return interrupted_flight(exc)
    finally:
        gs.close()
        _say_log(gs.log_path)


def cmd_fly(args) -> int:
    from .operations import MissionPolicy, parse_connections, plan_terrain

    log_path = _log_path(args, "fly", inputs=[args.plan, args.signing_key, args.sitl_bin])
    options = _link_options(args)
    plan, dep = _read_plan(args)
    connections = parse_connections(args.connect, dep) if args.connect else None
    if args.sitl:
        from sitl.bridge import find_binary, SitlError

        try:
            find_binary(args.sitl, args.sitl_bin)
        except SitlError as exc:
            raise InputError(str(exc)) from exc
    terrain = plan_terrain(plan, args.terrain, where=args.plan, required=args.altitude_frame != "relative")
    policy = MissionPolicy.from_plan(plan, autopilot=args.autopilot, hold_s=args.hold_s, fence=args.fence,
                                     altitude_frame=args.altitude_frame, terrain=terrain)
    if policy.fence and dep.airspace is None:
        raise InputError(f"--fence: {args.plan} has no airspace to fence (plan it with --airspace)")
    mode = "sim" if args.sim else "sitl" if args.sitl else "connect"
    return _fly_and_report(args, dep, policy=policy, options=options, mode=mode, log_path=log_path,
                           connections=connections, record=lambda gs: gs.record_plan_document(plan),
                           watch=watch_options(args, plan, dep))


def cmd_demo(args) -> int:
    """Bundled targets -> plan -> simulated fleet on loopback -> upload -> fly -> MCAP + PNG."""
    import time

    from .demo import bundled_targets_path, demo_terrain
    from .operations import LinkOptions, MissionPolicy, terrain_source, write_plan
    from .planning.fleet import default_fleet
    from .planning.pipeline import check_outputs, plan
    from .planning.targets import read_targets

    t0 = time.monotonic()
    _check_out_dir(args.out)
    fleet = default_fleet()
    check_outputs(args.out, [v.name for v in fleet.vehicles], force=args.force)
    log_path = _log_path(args, "demo", inputs=[args.airspace])
    targets = read_targets(str(bundled_targets_path()))
    dem = None if args.terrain is None else demo_terrain(args.terrain, args.out, force=args.force, say=_info)
    result = plan(targets, fleet, seed=args.seed, airspace=_read_airspace(args), terrain=dem)
    dep = result.deployment
    policy = MissionPolicy(autopilot=args.autopilot, terrain=terrain_source(dem) if dem is not None else None)
    written = write_plan(result, args.out, policy=policy)
    _info(f"planned {len(dep.poses)} vehicles over {len(targets)} demo targets, K = {result.clusters.k}; "
          f"{100 * dep.coverage_fraction:.1f}% of targets inside a footprint")
    _info(f"picture: {args.out}/plan.png ({len(written)} files in {args.out}/)")
    code = _fly_and_report(args, dep, policy=policy, options=LinkOptions(), mode="sim", log_path=log_path,
                           record=lambda gs: gs.record_plan(result))
    _info(f"demo finished in {time.monotonic() - t0:.1f} s")
    return code


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    # --debug and -v work before and after the command
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show per-vehicle progress")
    parser = Parser(
        prog=PROG, epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Plan where sensor drones stand and look, turn the plan into MAVLink missions, "
                    "upload them over UDP, TCP or a serial port, fly them, and record everything to MCAP.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-v", "--verbose", action="store_true", help="show per-vehicle progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, help_text: str):
        return sub.add_parser(name, help=help_text, parents=[common], epilog=EXIT_CODES,
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    p = add("plan", "plan a deployment from a targets CSV and a fleet")
    p.add_argument("--targets", metavar="CSV", help="targets CSV (lat, lon[, weight, id]); required "
                   "(missionplan demo-targets writes the bundled demo targets)")
    p.add_argument("--fleet", metavar="TOML", help="fleet file; default: 4 camera drones at 15/30/45/60 m")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default plans/)")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument("--clusters", type=count, metavar="K", help="fix the number of clusters (default: silhouette)")
    p.add_argument("--matcher", default="auto", choices=["auto", "global", "fast", "paper", "exhaustive"],
                   help="matching method (default auto; 'paper' is the paper's single-start ICP)")
    p.add_argument("--workers", type=count, metavar="N", help="processes for matching (default: all cores)")
    p.add_argument("--objective", choices=["auto", "detections", "emd"], default="auto",
                   help="what the plan maximises: the fleet's expected detections ('detections'), the "
                        "paper's earth-mover objective exactly as published ('emd'), or 'auto' (default): "
                        "detections up to 200 vehicles, emd for larger swarms")
    p.add_argument("--dask", metavar="SCHEDULER", help="send the match work to a Dask cluster, e.g. "
                   "tcp://scheduler.example:8786 (default: a local process pool)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], help="mission profile (default: fleet, else HEARTBEAT)")
    p.add_argument("--hold-s", type=positive, metavar="S",
                   help="hold the pose S seconds, then return to launch (default: loiter until told otherwise)")
    p.add_argument("--no-picture", action="store_true", help="skip plan.png")
    add_airspace_flags(p)
    p.add_argument("--upload", metavar="CONN", help=f"upload the missions right after planning ({CONN_FORMS})")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    add_terrain_flags(p)
    add_link_flags(p)
    add_log_flags(p)
    p.set_defaults(func=cmd_plan)

    p = add("demo-targets", "write the bundled demo targets (1000 targets, 5 clusters)")
    p.add_argument("--out", default="geo.csv", metavar="CSV", help="file to write (default geo.csv)")
    p.add_argument("--seed", type=seed, default=0, help="scenario seed (default 0: the bundled targets)")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    p.set_defaults(func=cmd_demo_targets)

    p = add("upload", "upload a plan's missions to vehicles")
    p.add_argument("plan", metavar="PLAN_JSON")
    p.add_argument("--connect", action="append", required=True, metavar="[NAME=]CONN",
                   help=f"{CONN_FORMS}; repeat NAME=CONN per vehicle")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    add_terrain_flags(p)
    add_link_flags(p)
    add_log_flags(p)
    p.set_defaults(func=cmd_upload)

    p = add("download", "download a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help=CONN_FORMS)
    p.add_argument("--sysid", type=sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    p.add_argument("--out", metavar="FILE", help="write QGC WPL 110 (.waypoints); default: print")
    add_type_flag(p, "download")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    add_link_flags(p)
    p.set_defaults(func=cmd_download)

    p = add("clear", "clear a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help=CONN_FORMS)
    p.add_argument("--sysid", type=sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    add_type_flag(p, "clear")
    add_link_flags(p)
    p.set_defaults(func=cmd_clear)

    p = add("sim", "run simulated MAVLink vehicles until Ctrl-C")
    p.add_argument("--vehicles", type=count,
                   help="how many (default 4): sysids 1..N on PORT, 254 per port, further links on PORT+1, ...; "
                        "with --plan the first N of the plan's vehicles (default all of them)")
    p.add_argument("--port", type=int, default=14550,
                   help="UDP port the vehicles listen on (default 14550; GCS: udpout:127.0.0.1:PORT)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot", help="profile (default ardupilot)")
    p.add_argument("--gcs", metavar="HOST:PORT", help="also send to a GCS listening there (GCS: udpin:)")
    p.add_argument("--speedup", type=positive, default=1.0, help="simulation speed-up (default 1)")
    p.add_argument("--telemetry-scale", type=positive, default=1.0, metavar="S",
                   help="multiply every telemetry period by S (5: position at 1 Hz), e.g. for swarms")
    p.add_argument("--home", metavar="LAT,LON", help="where the vehicles stand at start (degrees)")
    p.add_argument("--plan", metavar="PLAN_JSON", help="start at this plan's home")
    p.add_argument("--terrain", metavar="DEM", help="home at this DEM's ground; the vehicles ask for terrain")
    p.set_defaults(func=cmd_sim)

    p = add("replay", "read an MCAP log back")
    p.add_argument("log_file", metavar="LOG")
    p.add_argument("--vehicle", metavar="SYSID|LINK:SYSID|NAME",
                   help="only this vehicle (the summary, --messages, --export, --to, --reupload): its "
                        "sysid, LINK:SYSID where the log has the sysid on several links, or its name")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--messages", action="store_true", help="print the MAVLink conversation")
    g.add_argument("--export", metavar="DIR", help="re-export the recorded missions and plan")
    g.add_argument("--to", metavar="CONN", help="re-send the recorded vehicle stream to an endpoint")
    g.add_argument("--reupload", metavar="CONN", action="append",
                   help="upload the recorded missions again (recorded to a new log): CONN for every "
                        "vehicle, or repeated LINK=CONN / NAME=CONN (a recorded link label or a vehicle name)")
    p.add_argument("--speed", type=positive, metavar="X",
                   help="time scale for --to: recorded spacing / X (default 1)")
    add_log_flags(p)
    p.set_defaults(func=cmd_replay)

    p = add("fly", "upload, arm, take off and fly a plan; report pose errors")
    p.add_argument("plan", metavar="PLAN_JSON")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--sim", action="store_true", help="fly on our own simulated fleet")
    g.add_argument("--sitl", choices=["ardupilot", "px4"], help="launch real SITL instances")
    g.add_argument("--connect", action="append", metavar="[NAME=]CONN",
                   help=f"vehicles already running: {CONN_FORMS}; repeat NAME=CONN per vehicle")
    p.add_argument("--sitl-bin", metavar="PATH", help="SITL binary for --sitl (default: $MISSIONPLAN_<KIND>_BIN or PATH)")
    add_flight_flags(p, speedup_default=20.0, per_kind=True)
    p.add_argument("--home-tolerance-m", type=positive, default=50.0, metavar="M",
                   help="refuse to arm a vehicle whose own home (HOME_POSITION) is over M metres from "
                        "the plan's home (default 50)")
    p.add_argument("--ignore-home", action="store_true",
                   help="fly vehicles whatever home they report (no home check)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    p.add_argument("--fence", action="store_true", default=None,
                   help="switch the uploaded fence on before arming (ArduPilot FENCE_ENABLE, PX4 GF_ACTION; "
                        "default: the fleet file's 'fence' key)")
    add_terrain_flags(p)
    add_watch_flags(p)
    add_link_flags(p)
    add_log_flags(p)
    p.set_defaults(func=cmd_fly)

    p = add("demo", "bundled targets -> plan -> simulated fleet -> upload -> fly -> log")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default plans/)")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                   help="profile of the simulated fleet (default ardupilot)")
    add_airspace_flags(p)
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    p.add_argument("--terrain", nargs="?", const="", metavar="DEM", help="over terrain: this DEM, or with no "
                   "value the synthetic demo terrain (a 60 m hill; made up, written to OUT/demo_dem.tif)")
    add_flight_flags(p, speedup_default=20.0)
    add_log_flags(p)
    p.set_defaults(func=cmd_demo)

    p = add("demo-terrain", "write the synthetic demo terrain (a GeoTIFF DEM; not real terrain)")
    p.add_argument("--out", default="demo_dem.tif", metavar="TIF", help="file to write (default demo_dem.tif)")
    p.add_argument("--force", action="store_true", help="replace a file at --out that missionplan did not write")
    p.set_defaults(func=cmd_demo_terrain)
    parser.commands = sub.choices        # command name -> its parser
    return parser


def _terminated(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:       # named by the command's own parser, so the hint is its --help
        sub = parser.commands.get(getattr(args, "command", None)) or parser
        sub.error(f"unrecognized arguments: {' '.join(extra)}")
    args.argv = argv
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if getattr(args, "sitl", None):
        # SITL instances run in their own sessions: a SIGTERM must stop them as Ctrl-C does,
        # or they outlive us (and PX4 keeps its per-instance lock in /tmp)
        import signal

        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args.func(args) or 0)
    except MissionPlanError as exc:
        if args.debug:
            raise
        _err(exc.message)
        return exc.exit_code
    except KeyboardInterrupt:
        _err("interrupted")
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug of ours: say so in one line, traceback with --debug
        if args.debug:
            raise
        _err(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
