"""Reading a recorded run back: timeline summary, the MAVLink conversation, re-export,
re-sending the recorded frames to an endpoint, and re-uploading the recorded missions.

Every function takes the log's path, reads it with :func:`missionplan.log.reader.read_log`
(truncated logs are recovered and say so) and raises project errors only
(LogFormatError for the file, LinkError for an endpoint, InputError for a bad argument).

Vehicles: a sysid names a vehicle only within its link. In a log whose run had the same sysid
on several links, vehicles are shown as ``<label>:<sysid>`` (``north:12``) and the ``vehicle``
of every function (``--vehicle``) is a sysid (when only one link has it), ``<label>:<sysid>``
or the vehicle's name (:func:`select_vehicle`).
"""

from __future__ import annotations

import json
import math
import re
import socket
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

from .errors import InputError, LinkError, LogFormatError
from .log.reader import Log, RecordedFrame, read_log
from .log.topics import vehicle_prefix
from .run import VehicleKey
from .vehicles.mavlink_names import MAV_MISSION_RESULT

# --------------------------------------------------------------------------- formatting helpers


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    sec, rem = divmod(int(ns), 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(sec)) + f".{rem // 1_000_000:03d}Z"


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    if n < 1024 * 1024:
        return f"{n / 1024:.1f} KiB"
    return f"{n / (1024 * 1024):.1f} MiB"


def _result_name(value: Any) -> str:
    try:
        return MAV_MISSION_RESULT.get(int(value), str(value))
    except (TypeError, ValueError):
        return str(value)


# Fields worth a column per message, in this order; others show every field but the type.
_KEY_FIELDS: dict[str, tuple[str, ...]] = {
    "HEARTBEAT": ("type", "autopilot", "base_mode", "system_status"),
    "MISSION_COUNT": ("target_system", "count", "mission_type"),
    "MISSION_REQUEST": ("target_system", "seq", "mission_type"),
    "MISSION_REQUEST_INT": ("target_system", "seq", "mission_type"),
    "MISSION_ITEM_INT": ("target_system", "seq", "frame", "command", "current", "param1",
                         "param4", "x", "y", "z"),
    "MISSION_ITEM": ("target_system", "seq", "frame", "command", "x", "y", "z"),
    "MISSION_ACK": ("target_system", "type", "mission_type"),
    "MISSION_REQUEST_LIST": ("target_system", "mission_type"),
    "MISSION_CLEAR_ALL": ("target_system", "mission_type"),
    "MISSION_CURRENT": ("seq",),
    "GLOBAL_POSITION_INT": ("lat", "lon", "relative_alt", "hdg"),
}


def _fmt_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list) and len(value) > 8:
        return "[" + ",".join(str(v) for v in value[:8]) + ",…]"
    return str(value)


def _fmt_fields(name: str, fields: dict[str, Any]) -> str:
    keys = _KEY_FIELDS.get(name) or tuple(k for k in fields if k != "mavpackettype")
    parts = []
    for k in keys:
        if k in fields:
            v = fields[k]
            if name == "MISSION_ACK" and k == "type":
                parts.append(f"type={_result_name(v)}")
            else:
                parts.append(f"{k}={_fmt_value(v)}")
    text = " ".join(parts)
    return text if len(text) <= 160 else text[:159] + "…"


def _plan_lines(plan: dict[str, Any], sysid: int | None = None, name: str | None = None) -> list[str]:
    lines = []
    vehicles = plan.get("vehicles") if isinstance(plan.get("vehicles"), list) else []
    idle = plan.get("idle") if isinstance(plan.get("idle"), list) else []
    clusters = plan.get("clusters") if isinstance(plan.get("clusters"), dict) else {}
    coverage = plan.get("coverage") if isinstance(plan.get("coverage"), dict) else {}
    head = f"plan: {len(vehicles)} vehicle(s) deployed"
    if idle:
        head += f", {len(idle)} idle ({', '.join(map(str, idle))})"
    if "k" in clusters:
        head += f", {clusters['k']} cluster(s)"
    frac = coverage.get("fraction_inside")
    if isinstance(frac, (int, float)):
        head += f", {100.0 * frac:.1f} % of targets inside a footprint"
    lines.append(head)
    for v in vehicles:
        if not isinstance(v, dict) or (sysid is not None and v.get("sysid") != sysid):
            continue
        if name is not None and v.get("name") != name:
            continue
        try:
            lines.append(f"  {v.get('name', '?')} (sysid {v.get('sysid', '?')}): cluster {v.get('cluster', '?')}, "
                         f"{float(v['lat_deg']):.7f} {float(v['lon_deg']):.7f}, alt {float(v['alt_m']):.1f} m, "
                         f"yaw {float(v['yaw_deg']):.1f} deg")
        except (KeyError, TypeError, ValueError):
            lines.append(f"  {v.get('name', '?')} (sysid {v.get('sysid', '?')})")
    return lines + _airspace_lines(plan)


def _airspace_lines(plan: dict[str, Any]) -> list[str]:
    """The plan's zones and rally points, one line each (nothing for a plan without airspace)."""
    block = plan.get("airspace")
    if not isinstance(block, dict):
        return []
    zones = [z for z in block.get("zones") or () if isinstance(z, dict)]
    rally = [r for r in block.get("rally") or () if isinstance(r, dict)]
    ceiling = block.get("max_alt_m")
    lines = [f"airspace: {len(zones)} zone(s), {len(rally)} rally point(s), "
             + (f"ceiling {ceiling:g} m" if isinstance(ceiling, (int, float)) else "no ceiling")
             + (f", margin {block['margin_m']:g} m" if isinstance(block.get("margin_m"), (int, float)) else "")]
    for z in zones:
        if "radius_m" in z:
            c = z.get("center_lat_lon_deg") or ("?", "?")
            shape = f"circle of {z['radius_m']:g} m at {c[0]} {c[1]}"
        else:
            shape = f"polygon of {len(z.get('vertices_lat_lon_deg') or ())} vertices"
        lines.append(f"  {z.get('kind', '?')} zone {z.get('name', '?')}: {shape}")
    for r in rally:
        lines.append(f"  rally point {r.get('name', '?')}: {r.get('lat_deg')} {r.get('lon_deg')}, "
                     f"alt {r.get('alt_m')} m")
    unc = block.get("unconstrained")
    if isinstance(unc, dict) and isinstance(unc.get("detections_lost"), (int, float)):
        lines.append(f"  detections lost to the zones: {unc['detections_lost']:.1f} of "
                     f"{unc.get('expected_detections', float('nan')):.1f}")
    return lines


def _upload_text(result: dict[str, Any] | None) -> str:
    if result is None:
        return "-"
    if result.get("ok"):
        text = f"ok, {result.get('items', '?')} items"
        for key in ("fence_items", "rally_items"):
            if isinstance(result.get(key), int):
                text += f" + {result[key]} {key.split('_')[0]}"
        if "retries" in result:
            text += f", {result['retries']} {'retry' if result['retries'] == 1 else 'retries'}"
        if isinstance(result.get("elapsed_s"), (int, float)):
            text += f", {result['elapsed_s']:.2f} s"
        text += ", verified" if result.get("verified") else ", not verified"
        return text
    return "FAILED: " + str(result.get("error") or "no reason recorded")


def _inputs_text(inputs: dict[str, Any]) -> str:
    """Targets file and checksum, fleet, seed: flat keys (targets_file, targets_sha256) or the
    plan.json "inputs" layout (targets: {file, sha256, count}, fleet: {source, vehicle})."""
    parts = []
    targets = inputs.get("targets")
    name = inputs.get("targets_file") or (targets.get("file") if isinstance(targets, dict) else None)
    sha = inputs.get("targets_sha256") or (targets.get("sha256") if isinstance(targets, dict) else None)
    if name:
        text = f"targets {name}"
        if isinstance(targets, dict) and isinstance(targets.get("count"), int):
            text += f" ({targets['count']} target{'' if targets['count'] == 1 else 's'}"
            text += f", sha256 {str(sha)[:12]}…)" if sha else ")"
        elif sha:
            text += f" (sha256 {str(sha)[:12]}…)"
        parts.append(text)
    fleet = inputs.get("fleet")
    if isinstance(fleet, str):
        parts.append(f"fleet {fleet}")
    elif isinstance(fleet, dict):
        text = f"fleet {fleet.get('source', 'given')}"
        if isinstance(fleet.get("vehicle"), list):
            text += f" ({len(fleet['vehicle'])} vehicles)"
        parts.append(text)
    if inputs.get("seed") is not None:
        parts.append(f"seed {inputs['seed']}")
    return ", ".join(parts) if parts else json.dumps(inputs)[:160]


# --------------------------------------------------------------------------- vehicles


def vehicle_sysids(log: Log) -> list[int]:
    """The sysids a log has anything of (traffic, mission, events), on any link."""
    return sorted({k.sysid for k in log.vehicles()})


def vehicles(log: Log) -> list[VehicleKey]:
    """The vehicles a log has anything of, as (sysid, link label), in order."""
    return log.vehicles()


def _known(log: Log) -> list[VehicleKey]:
    return [k for k in log.vehicles() if k.sysid != 0]     # sysid 0: broadcasts, not a vehicle


def _have(log: Log, keys: Iterable[VehicleKey] | None = None) -> str:
    """The vehicles, as an error names them: ``1, 2``, or ``north:1 (a1), south:1 (b1)``."""
    keys = _known(log) if keys is None else list(keys)
    if not keys:
        return "none"
    if all(k.link is None for k in keys):
        return ", ".join(str(k.sysid) for k in keys)
    names = log.vehicle_names()
    return ", ".join(f"{k} ({names[k]})" if k in names else str(k) for k in keys)


def _describe(log: Log, key: VehicleKey) -> str:
    """``sysid 2``, or ``north:1 (a1)`` for a vehicle of a labelled link."""
    if key.link is None:
        return f"sysid {key.sysid}"
    name = log.vehicle_names().get(key)
    return f"{key} ({name})" if name else str(key)


def select_vehicle(log: Log, vehicle: Any) -> VehicleKey | None:
    """The vehicle ``vehicle`` names in the log: a sysid (int or digits; one link only may have
    it), ``<label>:<sysid>`` or a vehicle name; None for None. InputError (one line, exit 2)
    naming the vehicles recorded when it names none of them or several."""
    if vehicle is None:
        return None
    known = _known(log)
    if isinstance(vehicle, VehicleKey):
        if vehicle in known:
            return vehicle
        raise InputError(f"{log.path}: no vehicle {vehicle} in this log (vehicles recorded: {_have(log)})")
    text = str(vehicle).strip()
    if isinstance(vehicle, int) or re.fullmatch(r"\d+", text):
        sysid = int(text)
        hits = [k for k in known if k.sysid == sysid]
        if len(hits) == 1:
            return hits[0]
        if not hits:
            raise InputError(f"{log.path}: no vehicle with sysid {sysid} in this log "
                             f"(vehicles recorded: {_have(log)})")
        raise InputError(f"{log.path}: sysid {sysid} is on several links in this log "
                         f"({_have(log, hits)}): give LINK:SYSID or the vehicle's name")
    label, sep, sid = text.rpartition(":")
    if sep and label and sid.isdigit():
        key = VehicleKey(int(sid), label)
        if key in known:
            return key
        raise InputError(f"{log.path}: no vehicle {text} in this log (vehicles recorded: {_have(log)})")
    hits = [k for k, n in log.vehicle_names().items() if n == text and k in known]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise InputError(f"{log.path}: vehicle name {text!r} is on several links in this log "
                         f"({_have(log, hits)}): give LINK:SYSID")
    raise InputError(f"{log.path}: no vehicle {text!r} in this log (vehicles recorded: {_have(log)}; "
                     "give a sysid, LINK:SYSID or a vehicle name)")


def check_vehicle(log: Log, vehicle: Any) -> VehicleKey | None:
    """The vehicle ``vehicle`` names (:func:`select_vehicle`); InputError (one line) unless it is
    None or names exactly one vehicle of the log."""
    return select_vehicle(log, vehicle)


# --------------------------------------------------------------------------- summary


def summary(path: str | Path, *, sysid: Any = None, vehicle: Any = None, log: Log | None = None) -> str:
    """A timeline of the run: when, what, and per vehicle frames tx/rx, ACKs and upload result.
    With ``vehicle`` (or ``sysid``: see :func:`select_vehicle`), only that vehicle's plan line,
    row and flight result (InputError if the log has no such vehicle)."""
    log = log or read_log(path)
    only = check_vehicle(log, vehicle if vehicle is not None else sysid)
    names = log.vehicle_names()
    lines = []
    state = "complete" if log.complete else "truncated"
    lines.append(f"log: {log.path} ({state}, {_size(log.file_bytes)}, {log.message_count} messages, "
                 f"log schema {log.schema_version})")
    if log.recovered:
        lines.append(f"recovered: {log.message_count} messages from the first {log.recovered_bytes} of "
                     f"{log.file_bytes} bytes (the recording was cut off; later data is lost)")
    if log.skipped_chunks:
        spans = ", ".join(f"bytes {a}-{b}" for a, b in log.skipped_chunks)
        orphans = (f"; {log.skipped_messages} later messages whose channel it defined are lost too"
                   if log.skipped_messages else "")
        n = len(log.skipped_chunks)
        lines.append(f"damaged: skipped {n} chunk{'' if n == 1 else 's'} ({spans}) that failed "
                     f"their check; the messages in {'it' if n == 1 else 'them'} are lost, the rest was read"
                     f"{orphans}")
    start, end = log.start_ns, log.end_ns
    if start is not None and end is not None:
        lines.append(f"time: {_utc(start)} -> {_utc(end)} ({(end - start) / 1e9:.3f} s)")
    if log.command_line:
        lines.append("command: " + " ".join(log.command_line))
    if log.versions:
        lines.append("versions: " + ", ".join(f"{k} {v}" for k, v in log.versions.items()))
    inputs = log.inputs
    if inputs:
        lines.append("inputs: " + _inputs_text(inputs))
    plan = log.plan
    if plan:
        labelled_only = only is not None and only.link is not None
        lines.extend(_plan_lines(plan, None if only is None else only.sysid,
                                 names.get(only) if labelled_only else None))

    missions = log.vehicle_missions()
    frames = log.frames(vehicle=only)
    keys = log.vehicles() if only is None else [only]
    labelled = any(k.link is not None for k in keys)
    head = "link:sysid" if labelled else "sysid"
    width = max([len(head)] + [len(str(k)) for k in keys])
    align = "<" if labelled else ">"
    if keys:
        lines.append("")
        lines.append(f"{head:{align}{width}}  {'vehicle':<12} {'items':>5} {'tx':>5} {'rx':>5}  {'first':>8} "
                     f"{'last':>8}  {'acks':<24} upload")
    t0 = start or 0
    by_vehicle: dict[VehicleKey, list[RecordedFrame]] = {}
    for f in frames:
        by_vehicle.setdefault(f.vehicle, []).append(f)
    for key in keys:
        sysid = key.sysid
        mine = by_vehicle.get(key, [])
        tx = sum(1 for f in mine if f.direction == "tx")
        rx = len(mine) - tx
        acks = [f for f in mine if f.direction == "rx" and f.msg_name == "MISSION_ACK"]
        ack_events = log.vehicle_events("mission_ack", vehicle=key)
        if acks:
            ack_text = f"{len(acks)}, last {_result_name(acks[-1].fields.get('type'))}"
        elif ack_events:
            last = ack_events[-1].data
            val = last.get("result_name") or last.get("type", last.get("result"))
            ack_text = f"{len(ack_events)}, last {_result_name(val)}"
        else:
            ack_text = "-"
        results = log.vehicle_events("upload_result", vehicle=key)
        result = results[-1].data if results else None
        mission = missions.get(key)
        name = (result or {}).get("vehicle") or (mission.vehicle if mission else "")
        if sysid == 0 and not name:
            name = "(broadcast)"      # e.g. the ground station's own HEARTBEAT
        first = f"{(mine[0].log_time_ns - t0) / 1e9:7.3f}s" if mine else "-"
        last = f"{(mine[-1].log_time_ns - t0) / 1e9:7.3f}s" if mine else "-"
        items = str(len(mission.items)) if mission else "-"
        lines.append(f"{key!s:{align}{width}}  {str(name)[:12]:<12} {items:>5} {tx:>5} {rx:>5}  {first:>8} "
                     f"{last:>8}  {ack_text:<24} {_upload_text(result)}")
    if not keys:
        lines.append("no vehicle traffic recorded")
    lines.extend(_flight_lines(log, keys))
    lines.extend(_watch_lines(log, t0))
    return "\n".join(lines)


def _watch_lines(log: Log, t0: int) -> list[str]:
    """The watch after the arrival (``watching``): each loss (when, why, the autopilot's words),
    each re-plan (its figures, the new poses) and re-task (its timings), and how the watch ended."""
    started = log.messages.get("/run/watch_started", [])
    if not started:
        return []
    s = started[-1].data
    out = ["", f"watch: {len(s.get('vehicles', []))} vehicle(s) from {(started[-1].log_time_ns - t0) / 1e9:.3f}s, "
               f"on a loss {s.get('on_loss')}"]
    events = [(e.log_time_ns, "lost", e.data) for e in log.vehicle_events("vehicle_lost")]
    events += [(m.log_time_ns, name, m.data) for name in ("replan", "retask")
               for m in log.messages.get(f"/run/{name}", [])]
    for at, kind, d in sorted(events, key=lambda e: e[0]):
        when = f"{(at - t0) / 1e9:9.3f}s"
        if kind == "lost":
            out.append(f"  {when}  {d.get('line') or d.get('vehicle')} [{d.get('reason')}]")
        elif kind == "replan":
            fresh = d.get("fresh_detections") or 0.0
            share = f" ({d['detections'] / fresh:.1%} of a fresh plan's {fresh:.1f})" if fresh else ""
            out.append(f"  {when}  re-planned without {', '.join(d.get('lost', []))} ({d.get('chosen')}): "
                       f"{d.get('detections', 0.0):.1f} expected detections{share}; left where they were "
                       f"{d.get('hold_detections', 0.0):.1f}, before the loss {d.get('before_detections', 0.0):.1f}")
            for p in d.get("poses", []):
                out.append(f"             {p.get('name')} sysid {p.get('sysid')}: to {p.get('lat_deg'):.7f} "
                           f"{p.get('lon_deg'):.7f}, yaw {p.get('yaw_deg'):.1f} deg")
        else:
            t = d.get("timings") or {}
            arrived = "-" if t.get("arrived_s") is None else f"{t['arrived_s']:.1f} s"
            out.append(f"  {when}  re-task {'ok' if d.get('ok') else 'NOT COMPLETE'}: from the last heartbeat, "
                       f"missions verified {t.get('verified_s', 0.0):.1f} s, arrived {arrived}")
    ended = log.messages.get("/run/watch_ended", [])
    if ended:
        out.append(f"  watch ended: {ended[-1].data.get('ended')}")
    return out


def _flight_lines(log: Log, keys: list[VehicleKey]) -> list[str]:
    """The flight block: each flown vehicle's result with the columns ``fly`` printed (position,
    altitude, heading and gimbal errors), else its last recorded state (a run cut off or
    interrupted records no result)."""
    from .vehicles.flightreport import NONE

    def num(r: dict, k: str, fmt: str) -> str:
        v = r.get(k)
        return NONE if v is None else format(v, fmt)

    out = []
    for key in keys:
        results = log.vehicle_events("flight_result", vehicle=key)
        statuses = log.vehicle_events("flight_status", vehicle=key)
        if not results and not statuses:
            continue
        fixes = len(log.messages.get(vehicle_prefix(key) + "/position", ()))
        who = f"sysid {key.sysid}" if key.link is None else str(key)
        if results:
            r = results[-1].data
            gim = "" if r.get("gimbal_error_deg") is None else f", gimbal error {r['gimbal_error_deg']:+.2f} deg"
            errors = (f"position error {num(r, 'position_error_m', '.2f')} m, altitude error "
                      f"{num(r, 'alt_error_m', '+.2f')} m, heading error {num(r, 'heading_error_deg', '+.2f')} deg"
                      f"{gim}")
            if r.get("ok"):
                note = f"; {r['note']}" if r.get("note") else ""
                out.append(f"  {who} {r.get('vehicle', '')}: holding pose after {r.get('elapsed_s', 0):.1f} s, "
                           f"{errors} ({fixes} position fixes{note})")
            else:
                out.append(f"  {who} {r.get('vehicle', '')}: FAILED ({r.get('state')}): {r.get('error')}; "
                           f"{errors} ({fixes} position fixes)")
        else:
            st = statuses[-1].data
            out.append(f"  {who} {st.get('vehicle', '')}: no flight result recorded (the run was cut off); "
                       f"last state {st.get('state')}: {st.get('text')} ({fixes} position fixes)")
    return ["", "flight:", *out] if out else []


# --------------------------------------------------------------------------- messages


def messages(path: str | Path, sysid: Any = None, *, vehicle: Any = None,
             log: Log | None = None) -> Iterator[str]:
    """One line per recorded frame: time since start, direction, vehicle (``sysid N``, or
    ``<label>:<sysid>`` on a labelled link), message, key fields."""
    log = log or read_log(path)
    only = check_vehicle(log, vehicle if vehicle is not None else sysid)
    frames = log.frames(vehicle=only)
    t0 = log.start_ns or (frames[0].log_time_ns if frames else 0)
    width = max([9] + [len(str(f.vehicle)) for f in frames if f.link is not None])
    for f in frames:
        arrow = "->" if f.direction == "tx" else "<-"
        who = f"sysid {f.sysid:<3}" if f.link is None else f"{f.vehicle!s:<{width}}"
        yield (f"{(f.log_time_ns - t0) / 1e9:9.3f}s  {f.direction} {arrow} {who} "
               f"{f.msg_name:<22} {_fmt_fields(f.msg_name, f.fields)}")


# --------------------------------------------------------------------------- export


def export(path: str | Path, out_dir: str | Path, *, sysid: Any = None, vehicle: Any = None,
           log: Log | None = None) -> list[Path]:
    """Write the recorded missions (.waypoints and .plan per vehicle, named by the vehicle) and
    plan.json to out_dir. With ``vehicle`` (or ``sysid``), only that vehicle's mission files:
    plan.json is the whole fleet's plan (an upload of it would reach every vehicle), so it is
    not written then."""
    log = log or read_log(path)
    only = check_vehicle(log, vehicle if vehicle is not None else sysid)
    by_key = log.vehicle_missions()
    missions = list(by_key.values())
    if only is not None:
        missions = [by_key[only]] if only in by_key else []
        if not missions:
            raise InputError(f"{log.path}: no mission recorded for {_describe(log, only)} (nothing to export)")
    names = [m.vehicle for m in missions]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise LogFormatError(f"{log.path}: two recorded missions have the vehicle name {twice[0]!r} "
                             "(their files would overwrite each other): export them one at a time "
                             "with --vehicle LINK:SYSID")
    if not missions:
        raise LogFormatError(f"{log.path}: no missions recorded (nothing to export)")
    out = Path(out_dir)
    from .files import check_replaceable

    # never over the log being read nor over a file missionplan did not write
    outputs = [(f"{m.vehicle}.waypoints", "wpl") for m in missions] + \
        [(f"{m.vehicle}.plan", "qgc-plan") for m in missions] + \
        ([("plan.json", "plan-json")] if log.plan is not None and only is None else [])
    for name, kind in outputs:
        check_replaceable(out / name, "--export", (kind,), inputs=[path])
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create folder: {exc.strerror or exc}") from exc
    from .files import write_atomic
    from .vehicles.missionfiles import write_exports
    from .planning.planfile import dumps

    written = [Path(p) for p in (write_exports(missions, out) or [])]
    plan = log.plan
    if plan is not None and only is None:
        target = out / "plan.json"
        try:
            write_atomic(target, dumps(plan))
        except OSError as exc:
            raise InputError(f"{target}: cannot write: {exc.strerror or exc}") from exc
        written.append(target)
    return written


# --------------------------------------------------------------------------- send_to


class _Endpoint:
    """A plain socket for replay: udpout:HOST:PORT sends there; udpin:/udp:HOST:PORT listens and
    answers the first peer that speaks (pymavlink's meaning); tcp:HOST:PORT connects."""

    def __init__(self, connection: str, *, peer_timeout_s: float = 10.0):
        self.connection = connection
        scheme, _, rest = connection.partition(":")
        host, _, port_text = rest.rpartition(":")
        if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise LinkError(f"connection {connection!r}: expected SCHEME:HOST:PORT "
                            "(udpout:, udpin:, udp: or tcp:)")
        port = int(port_text)
        self.tcp = False
        try:
            if scheme == "udpout":
                self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.peer = (host, port)
            elif scheme in ("udpin", "udp"):
                self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((host, port))
                self.sock.settimeout(peer_timeout_s)
                try:
                    _, self.peer = self.sock.recvfrom(65535)
                except socket.timeout:
                    self.sock.close()
                    raise LinkError(f"connection {connection!r}: no peer sent anything within "
                                    f"{peer_timeout_s:g} s, so there is nobody to replay to") from None
            elif scheme == "tcp":
                self.sock = socket.create_connection((host, port), timeout=peer_timeout_s)
                self.peer = (host, port)
                self.tcp = True
            else:
                raise LinkError(f"connection {connection!r}: replay supports udpout:, udpin:, udp: "
                                "and tcp:")
        except OSError as exc:
            raise LinkError(f"connection {connection!r}: {exc.strerror or exc}") from exc

    def send(self, raw: bytes) -> None:
        try:
            if self.tcp:
                self.sock.sendall(raw)
            else:
                self.sock.sendto(raw, self.peer)
        except OSError as exc:
            raise LinkError(f"connection {self.connection!r}: send failed: {exc.strerror or exc}") from exc

    def close(self) -> None:
        self.sock.close()


def _select(log: Log, vehicle: VehicleKey | None, direction: str | None) -> list[RecordedFrame]:
    if direction in (None, "both", "all"):
        return log.frames(vehicle=vehicle)
    if direction not in ("tx", "rx"):
        raise InputError(f"direction {direction!r}: use 'rx' (vehicle to ground), 'tx' or 'both'")
    return log.frames(vehicle=vehicle, direction=direction)


def send_to(path: str | Path, connection: str, *, speed: float = 1.0, sysid: Any = None,
            direction: str | None = "rx", log: Log | None = None, vehicle: Any = None,
            peer_timeout_s: float = 10.0, sleep=time.sleep, clock=time.perf_counter) -> int:
    """Re-send recorded frames (raw bytes, exactly as recorded) to an endpoint, spaced as recorded
    divided by ``speed`` (``math.inf`` sends back to back). ``direction`` 'rx' (the default) sends
    what the vehicles sent, as if they were talking to the endpoint; 'tx' what the ground station
    sent; 'both' everything. Returns the number of frames sent."""
    try:
        speed = float(speed)
    except (TypeError, ValueError):
        raise InputError(f"speed {speed!r}: must be a number > 0") from None
    if not speed > 0 or math.isnan(speed):
        raise InputError(f"speed {speed!r}: must be > 0")
    log = log or read_log(path)
    only = check_vehicle(log, vehicle if vehicle is not None else sysid)
    frames = _select(log, only, direction)
    if not frames:
        return 0
    endpoint = _Endpoint(connection, peer_timeout_s=peer_timeout_s)
    sent = 0
    try:
        t_start = clock()
        first_ns = frames[0].log_time_ns
        for f in frames:
            if math.isfinite(speed):
                due = t_start + (f.log_time_ns - first_ns) / 1e9 / speed
                wait = due - clock()
                if wait > 0:
                    sleep(wait)
            endpoint.send(f.raw)
            sent += 1
    finally:
        endpoint.close()
    return sent


# --------------------------------------------------------------------------- reupload


def recorded_vehicle_missions(log: Log, vehicles: Iterable[Any] | None = None) -> dict:
    """The log's missions by vehicle (of ``vehicles`` only, when given: sysids, ``LABEL:SYSID``
    or names, see :func:`select_vehicle`) for a re-upload; InputError for a vehicle without
    one, LogFormatError when there are none."""
    by_key = log.vehicle_missions()
    if vehicles is not None:
        wanted = []
        for v in vehicles:
            if isinstance(v, int) and not any(k.sysid == v for k in _known(log)):
                raise InputError(f"{log.path}: no mission recorded for sysid {v}")
            key = select_vehicle(log, v)
            if key not in by_key:
                raise InputError(f"{log.path}: no mission recorded for {_describe(log, key)}")
            wanted.append(key)
        by_key = {k: by_key[k] for k in by_key if k in wanted}
    if not by_key:
        raise LogFormatError(f"{log.path}: no missions recorded (nothing to upload)")
    return by_key


def recorded_missions(log: Log, sysids: Iterable[Any] | None = None) -> list:
    """The missions of :func:`recorded_vehicle_missions`, as a list."""
    return list(recorded_vehicle_missions(log, sysids).values())


def reupload_missions(log: Log, connections: Any, vehicles: Iterable[Any] | None = None) -> list:
    """The missions a re-upload over ``connections`` sends (:func:`recorded_vehicle_missions`);
    InputError, too, when missions of one sysid from several links would go over one link (one
    connection string, or connections by sysid)."""
    by_key = recorded_vehicle_missions(log, vehicles)
    if not isinstance(connections, str) and not all(isinstance(k, int) for k in connections):
        return list(by_key.values())        # by vehicle name: each one's own link
    seen: dict[int, VehicleKey] = {}
    for key in by_key:
        other = seen.setdefault(key.sysid, key)
        if other != key:
            where = connections if isinstance(connections, str) else "connections by sysid"
            raise InputError(f"{log.path}: {_describe(log, other)} and {_describe(log, key)} both have "
                             f"sysid {key.sysid}, and {where} is one link per sysid: re-upload one of "
                             "them (--vehicle LINK:SYSID), or connect by vehicle name")
    return list(by_key.values())


def reupload_connections(log: Log, values: Sequence[str],
                         vehicles: Iterable[Any] | None = None) -> str | dict[str, str]:
    """``--reupload`` values -> what :func:`reupload` takes: one ``CONN`` for every vehicle, or
    ``KEY=CONN`` entries as ``--connect`` takes them (``operations.parse_connections``) over the
    recorded vehicles to re-upload (``vehicles``: as for :func:`recorded_vehicle_missions`),
    where a link is a recorded link label. InputError (exit 2) naming the bad value."""
    from .run import check_connection_string, parse_connections

    if len(values) == 1 and "=" not in values[0].split(":", 1)[0]:
        check_connection_string(values[0], "--reupload")
        return values[0]       # one link: reupload_missions refuses a sysid from two links
    rows = [(m.vehicle, k.sysid, k.link) for k, m in recorded_vehicle_missions(log, vehicles).items()]
    return parse_connections(values, rows, option="--reupload", where=str(log.path))


def reupload(path: str | Path, connections: Any, *, log: Log | None = None, sysids: Iterable[Any] | None = None,
             options: Any = None, recorder: Any = None, record_to: str | Path | None = None,
             command_line: Sequence[str] = (), progress: Any = None) -> list:
    """Upload the recorded missions again, through the façade (``operations.GroundStation``);
    one ``UploadResult`` per mission.

    ``connections``: one connection string, or a mapping vehicle name (or sysid) -> connection
    string (:func:`reupload_connections` makes it from ``--reupload`` values). ``sysids`` picks
    some of the recorded vehicles (sysids, ``LABEL:SYSID`` or names). Vehicles of one sysid from
    several links need ``connections`` by vehicle name (InputError otherwise); the new run labels
    their links again. The new upload is recorded to ``recorder`` (kept open), or to a new log
    at ``record_to`` (with ``command_line``); ``options`` are ``operations.LinkOptions``."""
    from .operations import GroundStation

    log = log or read_log(path)
    missions = reupload_missions(log, connections, sysids)
    with GroundStation(connections, vehicles=missions, options=options, recorder=recorder, log=record_to,
                       command_line=command_line, progress=progress) as gs:
        return gs.upload(missions)


__all__ = ["check_vehicle", "export", "messages", "recorded_missions", "recorded_vehicle_missions", "reupload",
           "reupload_connections", "reupload_missions",
           "select_vehicle", "send_to", "summary", "vehicle_sysids", "vehicles"]
