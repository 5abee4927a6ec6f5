"""Command line: parses arguments, calls the pipeline or the operations API, prints.

Start-up imports only the standard library: every command imports what it needs when it
runs, so ``missionplan --help`` stays fast. Nothing imports this module.

Why it is over 600 lines, kept whole: one short function per command plus the argparse
parser (about a third of the file); splitting the parser from its commands would spread each
command's flags and behaviour over two files.

Exit codes: 0 ok, 1 internal bug, 2 usage or input error, 3 planning infeasible,
4 vehicle or link failure, 5 recording failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import InputError, MissionPlanError

PROG = "missionplan"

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


def _err(msg: str) -> None:
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def _warn(msg: str) -> None:
    print(f"{PROG}: warning: {msg}", file=sys.stderr)


def _info(msg: str) -> None:
    print(msg, flush=True)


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
    from .log.recording import Recorder, check_log_path

    path = Path(args.log) if getattr(args, "log", None) else Recorder.default_path("logs", kind)
    check_log_path(path, [p for p in inputs if p])
    return path


def _open_recorder(args, path: Path | str | None, inputs=()):
    """The recorder for this run: ``path`` from ``_log_path``, or a command name (the log path
    is then chosen and checked here)."""
    if isinstance(path, str):
        path = _log_path(args, path, inputs)
    if path is None:
        return None
    from .log.recording import Recorder

    return Recorder(path, command_line=[PROG] + list(args.argv))


def _close_recorder(recorder) -> None:
    if recorder is not None:
        recorder.close()
        _info(f"log: {recorder.path}")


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


def _print_results(results) -> bool:
    from .vehicles.upload import format_result

    for r in results:
        _info("  " + format_result(r))
    return all(r.ok for r in results)


def _interrupted_upload(exc) -> int:
    """Ctrl-C during an upload: say what each vehicle was left with."""
    _print_results(exc.results)
    partial = [r for r in exc.results if r.error and "may now be partial" in r.error]
    done = [r for r in exc.results if r.ok]
    _info(f"{len(done)} of {len(exc.results)} vehicle(s) uploaded and verified before the interrupt")
    for r in partial:
        _warn(f"{r.vehicle} sysid {r.sysid}: its mission may be partial: upload it again before flying")
    _err("interrupted")
    return 130


def _progress(args, vehicles=(), links=None):
    """Per-vehicle progress lines with -v, else None. The operations report by vehicle name;
    a line reads ``uav1 sysid 1: ...`` (``a1 north:1: ...`` on a labelled link)."""
    if not args.verbose:
        return None
    from .console import vehicle_label

    links = links or {}
    label = {v.name: vehicle_label(v.name, v.sysid, links.get(v.name)) for v in vehicles}
    return lambda key, text: _info(f"  {label.get(key) or f'sysid {key}'}: {text}")


def _link_labels(dep, connections=None, mode: str = "connect") -> dict:
    """Vehicle name -> link label of a run (``{}`` when its sysids are unique)."""
    from .operations import link_labels

    if mode == "sim":           # fly_simulated gives every vehicle a link of its own
        connections = {p.name: p.name for p in dep.poses}
    elif mode == "sitl":        # SITL instances need distinct sysids
        return {}
    return link_labels(dep.poses, connections)


def record_plan_result(recorder, result, links=None) -> None:
    """Inputs, plan, GeoJSON and planned poses of a fresh plan, to the MCAP log (``links``:
    vehicle name -> link label, where the run's sysids repeat)."""
    from .planning.pipeline import plan_geojson

    links = links or {}
    recorder.record_inputs(result.plan["inputs"])
    recorder.record_plan(result.plan)
    recorder.record_geo(plan_geojson(result))
    for p in result.deployment.poses:
        recorder.record_pose(p.sysid, p.lat_deg, p.lon_deg, p.alt_m, link=links.get(p.name))


def _upload_and_report(gs, missions, silent) -> int:
    from .vehicles.upload import UploadInterrupted

    _info(f"uploading {len(missions)} mission(s)")
    try:
        results = gs.upload(missions, failed=silent)
    except UploadInterrupted as exc:
        return _interrupted_upload(exc)
    return 0 if _print_results(results) else _failed(results, "upload")


# --------------------------------------------------------------------------- commands


def cmd_plan(args) -> int:
    # every argument is checked before the first expensive step
    targets_path = _targets_path(args)
    _check_out_dir(args.out)
    log_path = _log_path(args, "plan", inputs=[targets_path, args.fleet, args.signing_key])
    link_options = _link_options(args)
    if args.upload:
        from .vehicles.link import check_connection_string

        check_connection_string(args.upload, "--upload")
    from .console import StageProgress
    from .planning.fleet import default_fleet, read_fleet
    from .operations import GroundStation, MissionPolicy, build_missions, parse_connections
    from .planning.pipeline import check_outputs, plan, summary_lines, write_outputs
    from .planning.targets import read_targets

    targets = read_targets(targets_path)
    fleet = read_fleet(args.fleet) if args.fleet else default_fleet()
    check_outputs(args.out, [v.name for v in fleet.vehicles], picture=not args.no_picture,
                  inputs=[targets_path, args.fleet, args.signing_key], force=args.force)
    stages = StageProgress.for_terminal()
    try:
        result = plan(targets, fleet, seed=args.seed, clusters=args.clusters, matcher=args.matcher,
                      workers=args.workers, objective=args.objective, dask=args.dask, progress=stages)
    finally:
        if stages is not None:
            stages.done()
    dep = result.deployment
    policy = MissionPolicy(autopilot=args.autopilot, hold_s=args.hold_s)
    gs = None
    silent: dict[str, str] = {}
    try:
        if args.upload:
            # the profile may come from the vehicles' HEARTBEAT: ask first (all at once), so
            # the exported files are exactly the missions that get uploaded
            gs = GroundStation(parse_connections([args.upload], dep), options=link_options,
                               progress=_progress(args, dep.poses), vehicles=dep.poses)
            missions, silent = gs.missions_for(dep, policy)
        else:
            missions = build_missions(dep, policy)
        result.plan["missions"] = {"autopilot": args.autopilot, "hold_s": args.hold_s,
                                   "autopilot_by_vehicle": {m.vehicle: m.autopilot for m in missions}}
        written = write_outputs(result, args.out, missions=missions, picture=not args.no_picture)
        for line in summary_lines(result):
            _info(line)
        _info(f"wrote {len(written)} files to {args.out}/ (plan.json, plan.geojson"
              f"{', plan.png' if not args.no_picture else ''}, per-vehicle .waypoints and .plan)")
        recorder = _open_recorder(args, log_path)
        try:
            if recorder is not None:
                # the fleet's named links label the poses where its sysids repeat
                record_plan_result(recorder, result, gs.labels if gs is not None else _link_labels(dep))
            if gs is None:
                return 0
            gs.attach_recorder(recorder)
            return _upload_and_report(gs, missions, silent)
        finally:
            _close_recorder(recorder)
    finally:
        if gs is not None:
            gs.close()


def cmd_demo_targets(args) -> int:
    from .demo import write_demo_targets

    _check_out_file(args.out)
    from .files import check_replaceable

    check_replaceable(args.out, "--out", ("targets-csv",), force=args.force)
    n = write_demo_targets(args.out, seed=args.seed)
    _info(f"wrote {n} demo targets to {args.out}")
    return 0


def _read_plan(args):
    from .planning.planfile import read_plan

    return read_plan(args.plan)


def cmd_upload(args) -> int:
    from .operations import GroundStation, MissionPolicy, parse_connections

    log_path = _log_path(args, "upload", inputs=[args.plan, args.signing_key])
    options = _link_options(args)
    plan, dep = _read_plan(args)
    connections = parse_connections(args.connect, dep)
    policy = MissionPolicy.from_plan(plan, autopilot=args.autopilot, hold_s=args.hold_s)
    links = _link_labels(dep, connections)
    recorder = _open_recorder(args, log_path)
    try:
        if recorder is not None:
            recorder.record_plan_document(plan, links=links)
        with GroundStation(connections, options=options, recorder=recorder, vehicles=dep.poses,
                           progress=_progress(args, dep.poses, links)) as gs:
            missions, silent = gs.missions_for(dep, policy)
            return _upload_and_report(gs, missions, silent)
    finally:
        _close_recorder(recorder)


def cmd_download(args) -> int:
    from .vehicles.link import check_connection_string
    from .operations import download

    check_connection_string(args.connect)
    if args.out:
        from .files import check_replaceable

        _check_out_file(args.out)
        check_replaceable(args.out, "--out", ("wpl",), inputs=[args.signing_key], force=args.force)
    got = download(args.connect, args.sysid, options=_link_options(args))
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
    from .vehicles.link import check_connection_string
    from .operations import clear

    check_connection_string(args.connect)
    clear(args.connect, args.sysid, options=_link_options(args))
    _info(f"cleared the mission of sysid {args.sysid}")
    return 0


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
        kw.update(home=(dep.home_lat_deg, dep.home_lon_deg), home_alt_m=float(dep.origin.alt_m),
                  sysids=sysids, autopilots=[policy.profile_for(p) or args.autopilot for p in poses])
        which = (f"{len(poses)} vehicle(s)" if len(poses) == len(dep.poses)
                 else f"the first {len(poses)} of the {len(dep.poses)} vehicles")
        _info(f"{which} of {args.plan} ({', '.join(p.name for p in poses)}) at its home "
              f"{dep.home_lat_deg:.7f},{dep.home_lon_deg:.7f}")
    return sim_main(vehicles=args.vehicles or 4, port=args.port, autopilot=args.autopilot, gcs=args.gcs,
                    speedup=args.speedup, telemetry_period_scale=args.telemetry_scale, **kw)


def cmd_replay(args) -> int:
    from . import replay
    from .log.recording import read_log

    # every option applies to the mode it belongs to, or is refused, before any work
    if args.speed is not None and not args.to:
        raise InputError("--speed applies only to --to (the time scale of the re-sent frames)")
    if (args.log or args.no_log) and not args.reupload:
        raise InputError("--log and --no-log apply only to --reupload (the other modes write no log)")
    if args.to:
        from .vehicles.link import check_connection_string

        check_connection_string(args.to, "--to")
    if args.reupload and args.log and not args.no_log:
        from .log.recording import check_log_path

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
        from .log.recording import Recorder

        sysids = [vehicle] if vehicle is not None else None
        conns = replay.reupload_connections(log, args.reupload, sysids)
        # nothing to upload, a vehicle without a link, or one sysid from two links for one
        # --reupload link: say so first
        replay.reupload_missions(log, conns, sysids)
        recorder = None
        if not args.no_log:
            path = Path(args.log) if args.log else Recorder.default_path("logs", "reupload")
            recorder = Recorder(path, command_line=[PROG] + list(args.argv))
        try:
            results = replay.reupload(args.log_file, conns, log=log, sink=recorder,
                                      sysids=sysids)
        finally:
            if recorder is not None:
                recorder.close()
                _info(f"log: {recorder.path}")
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
    return FlightSettings(**kw)


def _fly_and_report(args, dep, *, policy, options, recorder, mode: str, connections=None) -> int:
    from . import operations as ops
    from .console import VehicleProgress
    from .vehicles.flight import arrival_table, format_flight
    from .vehicles.upload import UploadInterrupted

    links = _link_labels(dep, connections, mode)
    live = VehicleProgress.for_vehicles(dep.poses, links) if not args.verbose else None
    progress = _progress(args, dep.poses, links) or live
    settings = _flight_settings(args)

    def uploaded(rep) -> None:
        if live is not None and live.tty:
            live.finish()
        _print_results(rep.results)
        _info(f"flying {sum(r.ok for r in rep.results)} vehicle(s)")

    common = dict(policy=policy, options=options, settings=settings, recorder=recorder,
                  progress=progress, on_uploaded=uploaded)
    try:
        if mode == "sim":
            report = ops.fly_simulated(dep, speedup=args.speedup or 20.0, on_started=_info, **common)
        elif mode == "sitl":
            run_dir = Path(recorder.path).with_suffix("") if recorder is not None else None
            report = ops.fly_sitl(dep, kind=args.sitl, binary=args.sitl_bin, speedup=args.speedup,
                                  on_started=_info, run_dir=run_dir, **common)
        else:
            report = ops.fly(dep, connections, **common)
    except UploadInterrupted as exc:
        return _interrupted_upload(exc)
    if live is not None:
        live.finish()
    for r in report.flights:
        if not r.ok:
            _info(format_flight(r))
    _info("")
    _info(arrival_table(report.missions, report.uploads, report.flights))
    if not all(r.ok for r in report.uploads):
        return _failed(report.uploads, "upload")
    if not all(r.ok for r in report.flights):
        return _failed(report.flights, "flight")
    return 0


def cmd_fly(args) -> int:
    from .operations import MissionPolicy, parse_connections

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
    policy = MissionPolicy.from_plan(plan, autopilot=args.autopilot, hold_s=args.hold_s)
    recorder = _open_recorder(args, log_path)
    try:
        mode = "sim" if args.sim else "sitl" if args.sitl else "connect"
        if recorder is not None:
            recorder.record_plan_document(plan, links=_link_labels(dep, connections, mode))
        return _fly_and_report(args, dep, policy=policy, options=options, recorder=recorder, mode=mode,
                               connections=connections)
    finally:
        _close_recorder(recorder)


def cmd_demo(args) -> int:
    """Bundled targets -> plan -> simulated fleet on loopback -> upload -> fly -> MCAP + PNG."""
    import time

    from .demo import bundled_targets_path
    from .planning.fleet import default_fleet
    from .operations import LinkOptions, MissionPolicy, build_missions
    from .planning.pipeline import check_outputs, plan, write_outputs
    from .planning.targets import read_targets

    t0 = time.monotonic()
    _check_out_dir(args.out)
    fleet = default_fleet()
    check_outputs(args.out, [v.name for v in fleet.vehicles], force=args.force)
    log_path = _log_path(args, "demo")
    targets = read_targets(str(bundled_targets_path()))
    result = plan(targets, fleet, seed=args.seed)
    dep = result.deployment
    policy = MissionPolicy(autopilot=args.autopilot)
    missions = build_missions(dep, policy)
    written = write_outputs(result, args.out, missions=missions)
    _info(f"planned {len(dep.poses)} vehicles over {len(targets)} demo targets, K = {result.clusters.k}; "
          f"{100 * dep.coverage_fraction:.1f}% of targets inside a footprint")
    _info(f"picture: {args.out}/plan.png ({len(written)} files in {args.out}/)")
    recorder = _open_recorder(args, log_path)
    try:
        if recorder is not None:
            record_plan_result(recorder, result, _link_labels(dep, mode="sim"))
        code = _fly_and_report(args, dep, policy=policy, options=LinkOptions(), recorder=recorder, mode="sim")
    finally:
        _close_recorder(recorder)
    _info(f"demo finished in {time.monotonic() - t0:.1f} s")
    return code


# --------------------------------------------------------------------------- parser


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def _seed(text: str) -> int:
    v = _int(text)
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"must be a whole number in 0..{2**32 - 1}, got {text}")
    return v


def _sysid(text: str) -> int:
    v = _int(text)
    if not 1 <= v <= 254:
        raise argparse.ArgumentTypeError(f"must be in 1..254, got {text}")
    return v


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _count(text: str) -> int:
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return v


def _add_log_flags(p) -> None:
    p.add_argument("--log", metavar="PATH", help="MCAP log to write (default logs/<UTC time>-<command>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not record an MCAP log")


def _add_link_flags(p) -> None:
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key: a file with 32 raw bytes, or a passphrase (hashed as MAVProxy does)")
    p.add_argument("--heartbeat-timeout-s", type=_positive, default=10.0, metavar="S",
                   help="how long to wait for a vehicle's HEARTBEAT (default 10)")


# --sitl px4's default speed-up and what was measured (demo plan, 4 PX4 v1.16 SIH instances, 2
# cores, 3 runs each; the table is in README.md); sitl/bridge.py holds the same default.
PX4_SPEEDUP_HELP = ("--sitl px4: the fastest speed-up that flew the 4-vehicle demo plan 3 times out of 3 "
                    "on 2 shared cores, PX4 v1.16 SIH; measured: 1 and 5 3/3; 2, 10 and 20 2/3, the "
                    "failures PX4's own simulated sensors falling behind its clock on a loaded machine; "
                    "see README.md")


def _add_flight_flags(p, *, speedup_default: float, per_kind: bool = False) -> None:
    if per_kind:
        from sitl.bridge import DEFAULT_SPEEDUP

        p.add_argument("--speedup", type=_positive, default=None,
                       help=f"simulation speed-up (default {speedup_default:g} for --sim and --sitl ardupilot; "
                            f"{DEFAULT_SPEEDUP['px4']:g} for {PX4_SPEEDUP_HELP})")
    else:
        p.add_argument("--speedup", type=_positive, default=speedup_default,
                       help=f"simulation speed-up for --sim and --sitl (default {speedup_default:g})")
    p.add_argument("--timeout-s", type=_positive, default=300.0,
                   help="per vehicle: seconds from arming to holding the pose (default 300)")
    p.add_argument("--ready-timeout-s", type=_positive, default=120.0, metavar="S",
                   help="per vehicle: vehicle seconds to wait for the autopilot to be ready to arm "
                        "(default 120)")
    p.add_argument("--link-timeout-s", type=_positive, default=None, metavar="S",
                   help="per vehicle: wall seconds of silence before it counts as lost (default 5; "
                        "30 with --sitl: a SITL starved of CPU stops, its clock with it)")


class _Parser(argparse.ArgumentParser):
    """argparse with the one documented error line, ``missionplan: error: <message>`` (exit 2),
    and where to look next instead of the usage block."""

    def error(self, message: str):
        self.exit(2, f"{PROG}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    # --debug and -v work before and after the command
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show per-vehicle progress")
    parser = _Parser(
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
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--clusters", type=_count, metavar="K", help="fix the number of clusters (default: silhouette)")
    p.add_argument("--matcher", default="auto", choices=["auto", "global", "fast", "paper", "exhaustive"],
                   help="matching method (default auto; 'paper' is the paper's single-start ICP)")
    p.add_argument("--workers", type=_count, metavar="N", help="processes for matching (default: all cores)")
    p.add_argument("--objective", choices=["auto", "detections", "emd"], default="auto",
                   help="what the plan maximises: the fleet's expected detections ('detections'), the "
                        "paper's earth-mover objective exactly as published ('emd'), or 'auto' (default): "
                        "detections up to 200 vehicles, emd for larger swarms")
    p.add_argument("--dask", metavar="SCHEDULER", help="send the match work to a Dask cluster, e.g. "
                   "tcp://scheduler.example:8786 (default: a local process pool)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], help="mission profile (default: fleet, else HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S",
                   help="hold the pose S seconds, then return to launch (default: loiter until told otherwise)")
    p.add_argument("--no-picture", action="store_true", help="skip plan.png")
    p.add_argument("--upload", metavar="CONN", help=f"upload the missions right after planning ({CONN_FORMS})")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_plan)

    p = add("demo-targets", "write the bundled demo targets (1000 targets, 5 clusters)")
    p.add_argument("--out", default="geo.csv", metavar="CSV", help="file to write (default geo.csv)")
    p.add_argument("--seed", type=_seed, default=0, help="scenario seed (default 0: the bundled targets)")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    p.set_defaults(func=cmd_demo_targets)

    p = add("upload", "upload a plan's missions to vehicles")
    p.add_argument("plan", metavar="PLAN_JSON")
    p.add_argument("--connect", action="append", required=True, metavar="[NAME=]CONN",
                   help=f"{CONN_FORMS}; repeat NAME=CONN per vehicle")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_upload)

    p = add("download", "download a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help=CONN_FORMS)
    p.add_argument("--sysid", type=_sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    p.add_argument("--out", metavar="FILE", help="write QGC WPL 110 (.waypoints); default: print")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    _add_link_flags(p)
    p.set_defaults(func=cmd_download)

    p = add("clear", "clear a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help=CONN_FORMS)
    p.add_argument("--sysid", type=_sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    _add_link_flags(p)
    p.set_defaults(func=cmd_clear)

    p = add("sim", "run simulated MAVLink vehicles until Ctrl-C")
    p.add_argument("--vehicles", type=_count,
                   help="how many (default 4): sysids 1..N on PORT, 254 per port, further links on PORT+1, ...; "
                        "with --plan the first N of the plan's vehicles (default all of them)")
    p.add_argument("--port", type=int, default=14550,
                   help="UDP port the vehicles listen on (default 14550; GCS: udpout:127.0.0.1:PORT)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot", help="profile (default ardupilot)")
    p.add_argument("--gcs", metavar="HOST:PORT", help="also send to a GCS listening there (GCS: udpin:)")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulation speed-up (default 1)")
    p.add_argument("--telemetry-scale", type=_positive, default=1.0, metavar="S",
                   help="multiply every telemetry period by S (5: position at 1 Hz), e.g. for swarms")
    p.add_argument("--home", metavar="LAT,LON", help="where the vehicles stand at start (degrees)")
    p.add_argument("--plan", metavar="PLAN_JSON", help="start at this plan's home")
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
    p.add_argument("--speed", type=_positive, metavar="X",
                   help="time scale for --to: recorded spacing / X (default 1)")
    _add_log_flags(p)
    p.set_defaults(func=cmd_replay)

    p = add("fly", "upload, arm, take off and fly a plan; report pose errors")
    p.add_argument("plan", metavar="PLAN_JSON")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--sim", action="store_true", help="fly on our own simulated fleet")
    g.add_argument("--sitl", choices=["ardupilot", "px4"], help="launch real SITL instances")
    g.add_argument("--connect", action="append", metavar="[NAME=]CONN",
                   help=f"vehicles already running: {CONN_FORMS}; repeat NAME=CONN per vehicle")
    p.add_argument("--sitl-bin", metavar="PATH", help="SITL binary for --sitl (default: $MISSIONPLAN_<KIND>_BIN or PATH)")
    _add_flight_flags(p, speedup_default=20.0, per_kind=True)
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_fly)

    p = add("demo", "bundled targets -> plan -> simulated fleet -> upload -> fly -> log")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default plans/)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                   help="profile of the simulated fleet (default ardupilot)")
    p.add_argument("--force", action="store_true",
                   help="replace files at the output paths that missionplan did not write (never an input)")
    _add_flight_flags(p, speedup_default=20.0)
    _add_log_flags(p)
    p.set_defaults(func=cmd_demo)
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
