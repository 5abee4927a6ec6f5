"""Command line. Start-up imports only the standard library: every command imports what it
needs when it runs, so ``missionplan --help`` stays fast.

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


def _err(msg: str) -> None:
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def _info(msg: str) -> None:
    print(msg, flush=True)


# --------------------------------------------------------------------------- helpers


def _load_fleet(args):
    from .fleet import default_fleet, read_fleet

    fleet = read_fleet(args.fleet) if args.fleet else default_fleet()
    return fleet


def _targets_path(args) -> str:
    if args.targets:
        return args.targets
    from .demo import bundled_targets_path

    return str(bundled_targets_path())


def _open_recorder(args, kind: str):
    """The MCAP recorder for this run, or None with --no-log."""
    if getattr(args, "no_log", False):
        return None
    from .recording import Recorder

    path = Path(args.log) if getattr(args, "log", None) else Recorder.default_path("logs", kind)
    return Recorder(path, command_line=[PROG] + list(args.argv))


def _parse_connect(values: list[str], deployment) -> str | dict[int, str]:
    """``--connect CONN`` (one link, vehicles by sysid) or ``--connect NAME=CONN`` / ``SYSID=CONN``."""
    from .link import check_connection_string

    if len(values) == 1 and "=" not in values[0].split(":", 1)[0]:
        check_connection_string(values[0])
        return values[0]
    by_name = {p.name: p.sysid for p in deployment.poses}
    by_sysid = {p.sysid for p in deployment.poses}
    out: dict[int, str] = {}
    for v in values:
        key, sep, conn = v.partition("=")
        if not sep or not conn or ":" not in conn:
            raise InputError(f"--connect {v!r}: expected CONN or NAME=CONN (e.g. uav1=udpout:127.0.0.1:14550)")
        if key in by_name:
            sysid = by_name[key]
        elif key.isdigit() and int(key) in by_sysid:
            sysid = int(key)
        else:
            raise InputError(f"--connect {v!r}: no vehicle named or with sysid {key!r} in the plan")
        check_connection_string(conn, f"--connect {v}")
        out[sysid] = conn
    missing = [p.name for p in deployment.poses if p.sysid not in out]
    if missing:
        raise InputError(f"--connect: no connection given for vehicle(s) {', '.join(missing)}")
    return out


def record_plan_result(recorder, result) -> None:
    """Inputs, plan, GeoJSON and planned poses of a fresh plan, to the MCAP log."""
    from .pipeline import plan_geojson

    recorder.record_inputs(result.plan["inputs"])
    recorder.record_plan(result.plan)
    recorder.record_geo(plan_geojson(result))
    for p in result.deployment.poses:
        recorder.record_pose(p.sysid, p.lat_deg, p.lon_deg, p.alt_m)


def _signing_key(args):
    if not getattr(args, "signing_key", None):
        return None
    from .link import load_signing_key

    return load_signing_key(args.signing_key)


def _build_missions(deployment, args, connections, signing_key):
    """Missions per vehicle; the autopilot profile from --autopilot, else fleet, else HEARTBEAT."""
    from .mission import build_mission

    missions = []
    saved = getattr(args, "plan_missions", None) or {}
    hold_s = getattr(args, "hold_s", None)
    if hold_s is None:
        hold_s = saved.get("hold_s")
    for pose in deployment.poses:
        ap = getattr(args, "autopilot", None) or saved.get("autopilot") or pose.autopilot
        if ap is None and connections is not None:
            from .upload import detect_autopilot

            conn = connections if isinstance(connections, str) else connections[pose.sysid]
            ap = detect_autopilot(conn, pose.sysid, signing_key=signing_key,
                                  heartbeat_timeout_s=args.heartbeat_timeout_s)
        missions.append(build_mission(pose, autopilot=ap or "ardupilot", home_lat_deg=deployment.home_lat_deg,
                                      home_lon_deg=deployment.home_lon_deg,
                                      hold_s=hold_s))
    return missions


def _failed(results, what: str) -> int:
    """The one error line for a run where some vehicles failed; exit code 4."""
    bad = [r for r in results if not r.ok]
    first = bad[0].error or ""
    _err(f"{what} failed for {len(bad)} of {len(results)} vehicle(s): {', '.join(r.vehicle for r in bad)}"
         f" (first: {first})")
    return 4


def _print_results(results) -> bool:
    from .upload import format_result

    for r in results:
        _info("  " + format_result(r))
    return all(r.ok for r in results)


def _upload(deployment, missions, connections, args, recorder, signing_key) -> int:
    from .upload import upload_fleet

    def progress(sysid: int, text: str) -> None:
        _info(f"  sysid {sysid}: {text}")

    if recorder is not None:
        for m in missions:
            recorder.record_mission(m)
    _info(f"uploading {len(missions)} mission(s)")
    results = upload_fleet(missions, connections, signing_key=signing_key, sink=recorder,
                           heartbeat_timeout_s=args.heartbeat_timeout_s,
                           progress=progress if args.verbose else None)
    ok = _print_results(results)
    return 0 if ok else _failed(results, "upload")


# --------------------------------------------------------------------------- commands


def cmd_plan(args) -> int:
    from .pipeline import plan, write_outputs
    from .targets import read_targets

    _check_out_dir(args.out)
    targets = read_targets(_targets_path(args))
    fleet = _load_fleet(args)
    result = plan(targets, fleet, seed=args.seed, clusters=args.clusters, matcher=args.matcher,
                  workers=args.workers)
    dep = result.deployment
    connections = _parse_connect([args.upload], dep) if args.upload else None
    signing_key = _signing_key(args)
    # With --upload the profile may come from the vehicles' HEARTBEAT: ask first, so that the
    # exported files are exactly the missions that get uploaded.
    missions = _build_missions(dep, args, connections, signing_key)
    result.plan["missions"] = {"autopilot": args.autopilot, "hold_s": args.hold_s,
                               "autopilot_by_vehicle": {m.vehicle: m.autopilot for m in missions}}
    written = write_outputs(result, args.out, missions=missions, picture=not args.no_picture)
    _info(f"planned {len(dep.poses)} vehicle(s) over {len(targets)} targets in K = {result.clusters.k} "
          f"clusters ({result.timings_s['total']:.2f} s)")
    for p in dep.poses:
        _info(f"  {p.name} sysid {p.sysid}: cluster {p.cluster}, {p.lat_deg:.7f} {p.lon_deg:.7f}, "
              f"alt {p.alt_m:g} m, yaw {p.yaw_deg:.1f} deg, cost {p.cost:.4g} m2")
    for name in dep.idle:
        _info(f"  {name}: idle (more vehicles than clusters)")
    for j in result.assignment.uncovered:
        _info(f"  cluster {j} ({int((result.clusters.labels == j).sum())} targets): no vehicle "
              "(more clusters than vehicles)")
    _info(f"coverage: {100 * dep.coverage_fraction:.1f}% of targets inside a footprint, "
          f"{dep.expected_detections:.1f} expected detections")
    _info(f"wrote {len(written)} files to {args.out}/ (plan.json, plan.geojson"
          f"{', plan.png' if not args.no_picture else ''}, per-vehicle .waypoints and .plan)")
    recorder = _open_recorder(args, "plan")
    code = 0
    try:
        if recorder is not None:
            record_plan_result(recorder, result)
        if connections is not None:
            code = _upload(dep, missions, connections, args, recorder, signing_key)
    finally:
        if recorder is not None:
            recorder.close()
            _info(f"log: {recorder.path}")
    return code


def _check_out_file(path: str) -> None:
    p = Path(path)
    if p.is_dir():
        raise InputError(f"--out {path}: is a directory, expected a file name")
    if not p.resolve().parent.is_dir():
        raise InputError(f"--out {path}: folder {p.resolve().parent} does not exist")


def _check_out_dir(path: str) -> None:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"--out {path}: exists and is not a folder")


def cmd_demo_targets(args) -> int:
    from .demo import write_demo_targets

    _check_out_file(args.out)
    n = write_demo_targets(args.out, seed=args.seed)
    _info(f"wrote {n} demo targets to {args.out}")
    return 0


def cmd_upload(args) -> int:
    from .planfile import read_plan

    plan, dep = read_plan(args.plan)
    args.plan_missions = plan.get("missions")
    connections = _parse_connect(args.connect, dep)
    signing_key = _signing_key(args)
    missions = _build_missions(dep, args, connections, signing_key)
    recorder = _open_recorder(args, "upload")
    try:
        if recorder is not None:
            recorder.record_plan(plan)
        return _upload(dep, missions, connections, args, recorder, signing_key)
    finally:
        if recorder is not None:
            recorder.close()
            _info(f"log: {recorder.path}")


def cmd_download(args) -> int:
    from .mission import describe_item, has_location
    from .missionfiles import to_wpl
    from .types import Mission
    from .upload import detect_autopilot, download_mission

    from .link import check_connection_string

    check_connection_string(args.connect)
    key = _signing_key(args)
    autopilot = detect_autopilot(args.connect, args.sysid, signing_key=key,
                                 heartbeat_timeout_s=args.heartbeat_timeout_s)
    items = download_mission(args.connect, args.sysid, signing_key=key,
                             heartbeat_timeout_s=args.heartbeat_timeout_s)
    if not args.out:
        if not items:
            _info(f"sysid {args.sysid} ({autopilot}) has no mission items")
        for it in items:
            _info(describe_item(it) + (f" yaw {it.param4:g} deg" if autopilot == "px4" and it.command in (16, 17, 18, 19)
                                       else ""))
        return 0
    _check_out_file(args.out)
    import os
    import tempfile

    if autopilot == "ardupilot" and items:
        home = items[0]                 # ArduPilot returns its home at seq 0
    else:
        autopilot = "px4" if autopilot != "ardupilot" else autopilot
        home = next((it for it in items if has_location(it.command, it.frame) and (it.x or it.y)), None)
    mission = Mission(vehicle=f"sysid{args.sysid}", sysid=args.sysid, autopilot=autopilot,
                      items=tuple(items), home_lat_deg=(home.x / 1e7) if home else 0.0,
                      home_lon_deg=(home.y / 1e7) if home else 0.0)
    out = Path(args.out)
    fd, tmp = tempfile.mkstemp(dir=out.resolve().parent, prefix=f".{out.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(to_wpl(mission))
    os.replace(tmp, out)
    _info(f"downloaded {len(items)} items from sysid {args.sysid} ({autopilot}) to {out}")
    return 0


def cmd_clear(args) -> int:
    from .link import check_connection_string
    from .upload import clear_mission

    check_connection_string(args.connect)
    clear_mission(args.connect, args.sysid, signing_key=_signing_key(args),
                  heartbeat_timeout_s=args.heartbeat_timeout_s)
    _info(f"cleared the mission of sysid {args.sysid}")
    return 0


def cmd_sim(args) -> int:
    from sitl.fleet import main as sim_main

    return sim_main(vehicles=args.vehicles, port=args.port, autopilot=args.autopilot, gcs=args.gcs,
                    speedup=args.speedup)


def cmd_replay(args) -> int:
    from . import replay

    if args.export:
        paths = replay.export(args.log_file, args.export)
        _info(f"exported {len(paths)} files to {args.export}/")
    elif args.to:
        from .link import check_connection_string

        check_connection_string(args.to, "--to")
        n = replay.send_to(args.log_file, args.to, speed=args.speed, sysid=args.vehicle)
        _info(f"sent {n} recorded frames to {args.to}")
    elif args.reupload:
        from .link import check_connection_string
        from .recording import Recorder, check_log_path, read_log

        check_connection_string(args.reupload, "--reupload")
        if args.log and not args.no_log:
            check_log_path(args.log, [args.log_file])     # the log being read is an input
        log = read_log(args.log_file)
        recorder = None
        if not args.no_log:
            path = Path(args.log) if args.log else Recorder.default_path("logs", "reupload")
            recorder = Recorder(path, command_line=[PROG] + list(args.argv))
        try:
            results = replay.reupload(args.log_file, args.reupload, log=log, sink=recorder,
                                      sysids=[args.vehicle] if args.vehicle is not None else None)
        finally:
            if recorder is not None:
                recorder.close()
                _info(f"log: {recorder.path}")
        return 0 if _print_results(results) else _failed(results, "re-upload")
    elif args.messages:
        for line in replay.messages(args.log_file, sysid=args.vehicle):
            _info(line)
    else:
        _info(replay.summary(args.log_file))
    return 0


def cmd_fly(args) -> int:
    from .flight import fly_command

    return fly_command(args)


def cmd_demo(args) -> int:
    from .flight import demo_command

    return demo_command(args)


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Plan where sensor drones stand and look, turn the plan into MAVLink missions, "
                    "upload them over UDP/TCP, and record everything to MCAP.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("-v", "--verbose", action="store_true", help="show per-vehicle progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plan", help="plan a deployment from a targets CSV and a fleet")
    p.add_argument("--targets", metavar="CSV", help="targets CSV (lat, lon[, weight, id]); default: bundled demo")
    p.add_argument("--fleet", metavar="TOML", help="fleet file; default: 4 camera drones at 15/30/45/60 m")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default plans/)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--clusters", type=_count, metavar="K", help="fix the number of clusters (default: silhouette)")
    p.add_argument("--matcher", default="auto", choices=["auto", "global", "fast", "paper", "exhaustive"],
                   help="matching method (default auto; 'paper' is the paper's single-start ICP)")
    p.add_argument("--workers", type=_count, metavar="N", help="processes for matching (default: all cores)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], help="mission profile (default: fleet, else HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S",
                   help="hold the pose S seconds, then return to launch (default: loiter until told otherwise)")
    p.add_argument("--no-picture", action="store_true", help="skip plan.png")
    p.add_argument("--upload", metavar="CONN", help="upload the missions right after planning")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("demo-targets", help="write the bundled demo targets (1000 targets, 5 clusters)")
    p.add_argument("--out", default="geo.csv", metavar="CSV", help="file to write (default geo.csv)")
    p.add_argument("--seed", type=_seed, default=0, help="scenario seed (default 0: the bundled targets)")
    p.set_defaults(func=cmd_demo_targets)

    p = sub.add_parser("upload", help="upload a plan's missions to vehicles")
    p.add_argument("plan", metavar="PLAN_JSON")
    p.add_argument("--connect", action="append", required=True, metavar="[NAME=]CONN",
                   help="udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT; repeat NAME=CONN per vehicle")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_upload)

    p = sub.add_parser("download", help="download a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help="udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT")
    p.add_argument("--sysid", type=_sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    p.add_argument("--out", metavar="FILE", help="write QGC WPL 110 (.waypoints); default: print")
    _add_link_flags(p)
    p.set_defaults(func=cmd_download)

    p = sub.add_parser("clear", help="clear a vehicle's mission")
    p.add_argument("--connect", required=True, metavar="CONN", help="udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT")
    p.add_argument("--sysid", type=_sysid, default=1, help="the vehicle's MAVLink system id (default 1)")
    _add_link_flags(p)
    p.set_defaults(func=cmd_clear)

    p = sub.add_parser("sim", help="run simulated MAVLink vehicles until Ctrl-C")
    p.add_argument("--vehicles", type=_count, default=4, help="how many (sysids 1..N, default 4)")
    p.add_argument("--port", type=int, default=14550,
                   help="UDP port the vehicles listen on (default 14550; GCS: udpout:127.0.0.1:PORT)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot", help="profile (default ardupilot)")
    p.add_argument("--gcs", metavar="HOST:PORT", help="also send to a GCS listening there (GCS: udpin:)")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulation speed-up (default 1)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("replay", help="read an MCAP log back")
    p.add_argument("log_file", metavar="LOG")
    p.add_argument("--vehicle", type=_sysid, metavar="SYSID",
                   help="only this vehicle (with --messages, --to and --reupload)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--messages", action="store_true", help="print the MAVLink conversation")
    g.add_argument("--export", metavar="DIR", help="re-export the recorded missions and plan")
    g.add_argument("--to", metavar="CONN", help="re-send the recorded vehicle stream to an endpoint")
    g.add_argument("--reupload", metavar="CONN", help="upload the recorded missions again (recorded to a new log)")
    p.add_argument("--speed", type=_positive, default=1.0, help="time scale for --to (default 1)")
    _add_log_flags(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("fly", help="upload, arm, take off and fly a plan; report pose errors")
    p.add_argument("plan", metavar="PLAN_JSON")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--sim", action="store_true", help="fly on our own simulated fleet")
    g.add_argument("--sitl", choices=["ardupilot", "px4"], help="launch real SITL instances")
    g.add_argument("--connect", action="append", metavar="[NAME=]CONN", help="vehicles already running")
    p.add_argument("--sitl-bin", metavar="PATH", help="SITL binary for --sitl (default: $MISSIONPLAN_<KIND>_BIN or PATH)")
    p.add_argument("--speedup", type=_positive, default=20.0, help="simulation speed-up for --sim (default 20)")
    p.add_argument("--timeout-s", type=_positive, default=300.0, help="arrival timeout per vehicle (default 300)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"],
                   help="mission profile (default: as planned, else the fleet file, else the HEARTBEAT)")
    p.add_argument("--hold-s", type=_positive, metavar="S", help="hold S seconds, then return (default: as planned)")
    _add_link_flags(p)
    _add_log_flags(p)
    p.set_defaults(func=cmd_fly)

    p = sub.add_parser("demo", help="bundled targets -> plan -> simulated fleet -> upload -> fly -> log")
    p.add_argument("--out", default="plans", metavar="DIR", help="output folder (default plans/)")
    p.add_argument("--speedup", type=_positive, default=20.0, help="simulation speed-up (default 20)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot",
                   help="profile of the simulated fleet (default ardupilot)")
    p.add_argument("--timeout-s", type=_positive, default=300.0, help="arrival timeout per vehicle (default 300)")
    _add_log_flags(p)
    p.set_defaults(func=cmd_demo, heartbeat_timeout_s=10.0, hold_s=None, signing_key=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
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
