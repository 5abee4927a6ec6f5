"""Mission transfer over real links: a whole fleet at once, plus download and clear.

``upload_fleet`` opens one ``Link`` per distinct connection string and runs one select loop
over all of them in the calling thread (``missionplan.vehicles.driver``). Every vehicle is an
``UploadJob`` -- a step machine (heartbeat -> upload -> read-back -> done) around the pure
transfers of ``missionplan.vehicles.transfer``, fed messages and an injected clock, so tests drive it
with a fake clock -- and the loop feeds each job the frames of its sysid and ticks its
timers, so a slow or dead vehicle never holds the others up. ``detect_autopilots`` reads every
vehicle's HEARTBEAT the same way, all at once, each with its own timeout.

Ctrl-C during an upload ends every unfinished job with what it left on the vehicle
(unchanged, possibly partial, or sent but not verified) and raises ``UploadInterrupted``
carrying every vehicle's result.

Every upload is verified by downloading the mission back and comparing it with
``readback.compare_readback`` (per autopilot profile). A vehicle is reported ``ok`` only
when its read-back matches (or, with ``verify=False``, when it acknowledged with
ACCEPTED). A lost final ACK is never taken as success: the read-back decides.

Timeouts and retries follow the mission protocol (1.5 s, 5 retries); on TIMEOUT or a
protocol error the whole transfer is tried again, up to ``attempts`` times.

Events to the sink: ``mission_ack`` for every MISSION_ACK received, ``upload_result`` per
vehicle, ``transfer`` when a transfer ends; frames go through the link.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

from ..errors import LinkError, TransferError
from .driver import drive
from .flight import StatusTextChunks
from .link import Link, autopilot_name, mavlink
from .transfer import (TRANSIENT_CODES, ClearTransfer, DownloadTransfer, TransferOutcome,
                       UploadTransfer)
from ..types import EventSink, Mission, MissionItem, NullSink, UploadResult

__all__ = ["upload_fleet", "upload_on_link", "upload_with_pool", "download_mission", "clear_mission",
           "detect_autopilot", "detect_autopilots", "format_result", "TransferSettings", "UploadJob",
           "HeartbeatWait", "UploadInterrupted"]

Progress = Callable[[int, str], None]


@dataclass(frozen=True)
class TransferSettings:
    timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5
    attempts: int = 3               # whole-transfer tries after TIMEOUT / protocol errors
    no_space_patience_s: float = 4.0


def _compare(sent: Sequence[MissionItem], received: Sequence[MissionItem],
             autopilot: str) -> str | None:
    from .readback import compare_readback
    return compare_readback(sent, received, autopilot)


def format_result(r: UploadResult) -> str:
    """The one result line per vehicle, as the CLI prints it."""
    head = f"{r.vehicle} sysid {r.sysid}: "
    stats = (f"{r.items} item{'' if r.items == 1 else 's'}, {r.retries} "
             f"{'retry' if r.retries == 1 else 'retries'}, {r.elapsed_s:.2f} s")
    if r.ok:
        return head + f"ok, {stats}, " + ("verified" if r.verified else "not verified")
    return head + f"FAILED, {stats}: {r.error}"


def _ack_payload(fields: Mapping[str, Any], sysid: int, vehicle: str, phase: str) -> dict[str, Any]:
    from .transfer import ack_message
    code, text = ack_message(int(fields.get("type", 1)))
    return {"vehicle": vehicle, "sysid": sysid, "phase": phase,
            "type": int(fields.get("type", 1)), "result": code, "text": text,
            "mission_type": int(fields.get("mission_type", 0) or 0)}


Now = Callable[[], float]
Send = Callable[[str, dict[str, Any]], None]
_MISSION_OPERATION_CANCELLED = 15
_TEXTS_KEPT = 3                       # the vehicle's last STATUSTEXTs quoted in a failure
_READINESS_TEXTS = ("PreArm:", "Arm:", "Preflight", "Arming denied")   # not about the mission
_INVALID_AUTOPILOT = mavlink.MAV_AUTOPILOT_INVALID   # a ground station's HEARTBEAT


def _heartbeat_autopilot(fields: Mapping[str, Any]) -> str | None:
    ap = int(fields.get("autopilot", _INVALID_AUTOPILOT))
    return None if ap == _INVALID_AUTOPILOT else autopilot_name(ap)


class HeartbeatWait:
    """Wait for one vehicle's HEARTBEAT (a step machine for ``driver.drive``).

    ``autopilot`` is 'ardupilot' | 'px4' | 'generic' | 'unknown(N)' once heard; ``error`` the
    one line when nothing valid came within ``timeout_s`` (``why_silent`` adds what the link
    saw instead, e.g. heartbeats that fail the signature check).
    """

    def __init__(self, sysid: int, *, now: Now, timeout_s: float, connection: str = "",
                 why_silent: Callable[[int], str | None] | None = None):
        self.sysid = sysid
        self.now = now
        self.timeout_s = timeout_s
        self.connection = connection
        self.why_silent = why_silent
        self.started = now()
        self.autopilot: str | None = None
        self.error: str | None = None

    @property
    def done(self) -> bool:
        return self.autopilot is not None or self.error is not None

    def deadline(self) -> float:
        return self.started + self.timeout_s

    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if msg_name == "HEARTBEAT" and not self.done:
            self.autopilot = _heartbeat_autopilot(fields)

    def tick(self) -> None:
        if not self.done and self.now() >= self.started + self.timeout_s:
            self.error = no_heartbeat_message(self.sysid, self.connection, self.timeout_s,
                                              self.why_silent)

    def fail(self, message: str) -> None:
        if not self.done:
            self.error = message


def no_heartbeat_message(sysid: int, connection: str, timeout_s: float,
                         why_silent: Callable[[int], str | None] | None = None) -> str:
    why = why_silent(sysid) if why_silent is not None else None
    base = f"no heartbeat from sysid {sysid} on {connection} within {timeout_s:g} s"
    return f"{base}: {why}" if why else base


class UploadJob:
    """One vehicle's way through heartbeat -> upload -> verify -> done, as a step machine.

    No socket and no clock: ``handle(msg_name, fields)`` feeds it the vehicle's frames,
    ``tick()`` the passing of time read from ``now()``; it talks through ``send``. ``result``
    is set exactly once. ``interrupt()`` ends it when the run is stopped, saying whether the
    vehicle's mission may now be partial.
    """

    def __init__(self, mission: Mission, *, now: Now, send: Send, own_sysid: int = 255,
                 settings: TransferSettings | None = None, verify: bool = True,
                 heartbeat_timeout_s: float = 10.0, sink: EventSink | None = None,
                 progress: Progress | None = None, connection: str = "",
                 why_silent: Callable[[int], str | None] | None = None, progress_key: Any = None):
        self.mission = mission
        self.now = now
        self._send_fn = send
        self.own_sysid = own_sysid
        self.settings = settings or TransferSettings()
        self.verify = verify
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.sink = sink or NullSink()
        self.progress = progress
        self.progress_key = mission.sysid if progress_key is None else progress_key
        self.connection = connection
        self.why_silent = why_silent
        self.phase = "heartbeat"
        self.transfer: Any = None
        self.attempt = 0
        self.verify_attempt = 0
        self.retries = 0
        self.started = now()
        self.autopilot: str | None = None
        self.upload_outcome: TransferOutcome | None = None
        self.result: UploadResult | None = None
        self.items_sent_ever = False      # something of the new mission reached the vehicle
        self._last_progress = ""
        self.vehicle_texts: list[str] = []   # the vehicle's STATUSTEXTs since the upload began
        self._chunks = StatusTextChunks()
        self._why_again = ""

    @property
    def sysid(self) -> int:
        return self.mission.sysid

    @property
    def done(self) -> bool:
        return self.result is not None

    def deadline(self) -> float:
        if self.phase == "heartbeat":
            return self.started + self.heartbeat_timeout_s
        d = self.transfer.deadline if self.transfer is not None else None
        return d if d is not None else self.now()

    def _say(self, text: str) -> None:
        if self.progress is not None and text != self._last_progress:
            self._last_progress = text
            try:
                self.progress(self.progress_key, text)
            except Exception:  # noqa: BLE001 - a progress display must not break the upload
                pass

    # -- transitions
    def _send(self, name: str, fields: dict[str, Any]) -> None:
        if name == "MISSION_COUNT" and self.phase == "upload":
            self.items_sent_ever = True
        self._send_fn(name, fields)

    def _new(self, cls: type, **kw: Any) -> Any:
        s = self.settings
        t = cls(target_sysid=self.sysid, now=self.now, send=self._send,
                timeout_s=s.timeout_s, item_timeout_s=s.item_timeout_s, retries=s.retries,
                own_sysid=self.own_sysid, **kw)
        t.start()
        return t

    def _start_upload(self) -> None:
        self.phase = "upload"
        self.attempt += 1
        self.transfer = self._new(UploadTransfer, items=self.mission.items,
                                  no_space_patience_s=self.settings.no_space_patience_s)
        self._say(f"uploading {len(self.mission.items)} items"
                  + (f" (attempt {self.attempt}{self._why_again})" if self.attempt > 1 else ""))
        self._after_step()

    def _start_verify(self) -> None:
        self.phase = "verify"
        self.verify_attempt += 1
        self.transfer = self._new(DownloadTransfer)
        self._say("reading back")
        self._after_step()

    def _finish(self, ok: bool, error: str | None, verified: bool, *, interrupted: bool = False) -> None:
        if self.done:
            return
        if not ok and error is not None and self.vehicle_texts and not interrupted:
            error = f"{error} (the vehicle said: {self._texts()})"
        t = self.transfer
        if t is not None and not t.done:
            t.cancel()
        self.transfer = None
        self.phase = "done"
        self.result = UploadResult(
            vehicle=self.mission.vehicle, sysid=self.sysid, ok=ok,
            items=len(self.mission.items), retries=self.retries,
            elapsed_s=self.now() - self.started, verified=verified,
            error=None if ok else " ".join(str(error).split()))
        payload = asdict(self.result)
        payload["autopilot"] = self.autopilot
        payload["connection"] = self.connection
        payload["transfer_code"] = self.upload_outcome.code if self.upload_outcome else None
        payload["interrupted"] = interrupted
        self.sink.event("upload_result", payload)
        self._say("uploaded and verified" if ok and verified else "uploaded" if ok else "upload FAILED")

    def fail(self, message: str) -> None:
        self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}): {message}", False)

    def interrupt(self) -> None:
        """The run was stopped (Ctrl-C): end now, saying what state the vehicle is left in."""
        if self.done:
            return
        if self.items_sent_ever and self.phase == "upload":
            why = "interrupted during upload: the vehicle's mission may now be partial"
        elif self.phase == "verify":
            why = "interrupted while reading back: the mission was sent but is not verified"
        else:
            why = "interrupted before upload: the vehicle's mission is unchanged"
        self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}): {why}", False, interrupted=True)

    # -- driving
    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if self.done:
            return
        if msg_name == "MISSION_ACK":
            self.sink.event("mission_ack", _ack_payload(fields, self.sysid, self.mission.vehicle, self.phase))
        if msg_name == "STATUSTEXT" and self.phase != "heartbeat":
            text, more = self._chunks.add(fields)
            if more and self.vehicle_texts and text.startswith(self.vehicle_texts[-1]):
                self.vehicle_texts.pop()          # the rest of a long text, in a second chunk
            if text and not text.startswith(_READINESS_TEXTS) and text not in self.vehicle_texts[-_TEXTS_KEPT:]:
                self.vehicle_texts.append(text)
        if self.phase == "heartbeat":
            if msg_name == "HEARTBEAT":
                ap = _heartbeat_autopilot(fields)
                if ap is not None:
                    self._on_heartbeat(ap)
            return
        self.transfer.handle(msg_name, fields)
        self._after_step()

    def _texts(self) -> str:
        return "; ".join(f'"{t}"' for t in self.vehicle_texts[-_TEXTS_KEPT:])

    def _on_heartbeat(self, autopilot: str) -> None:
        self.autopilot = autopilot
        want = self.mission.autopilot
        if autopilot in ("ardupilot", "px4") and want in ("ardupilot", "px4") and want != autopilot:
            self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}) reports "
                         f"{'an' if autopilot == 'ardupilot' else 'a'} {autopilot} autopilot but its "
                         "mission was built for "
                         f"{want} (use --autopilot {autopilot})", False)
            return
        self._start_upload()

    def tick(self) -> None:
        if self.done:
            return
        if self.phase == "heartbeat":
            if self.now() >= self.started + self.heartbeat_timeout_s:
                self._finish(False, no_heartbeat_message(self.sysid, self.connection,
                                                         self.heartbeat_timeout_s, self.why_silent), False)
            return
        self.transfer.tick()
        self._after_step()

    def _after_step(self) -> None:
        t = self.transfer
        if t is None:
            return
        if not t.done:
            if self.phase == "upload":
                n = len(self.mission.items)
                self._say(f"uploading {min(n, t.items_sent)}/{n}")
            return
        out: TransferOutcome = t.result
        self.retries += out.retries
        self.sink.event("transfer", {"vehicle": self.mission.vehicle, "sysid": self.sysid,
                                     "phase": self.phase, "ok": out.ok, "code": out.code,
                                     "message": out.message, "retries": out.retries})
        if self.phase == "upload":
            self.upload_outcome = out
            if out.ok or out.needs_verification:
                if self.verify or out.needs_verification:
                    self.verify_attempt = 0
                    self._start_verify()
                else:
                    self._finish(True, None, False)
            elif out.code in TRANSIENT_CODES and self.attempt < self.settings.attempts:
                # the whole transfer again from MISSION_COUNT (PX4 drops a transfer whose items
                # stop coming for 5 s of its own clock, then refuses the rest "No transfer")
                self.retries += 1
                self._why_again = f" after {out.code}" + (f"; the vehicle said: {self._texts()}"
                                                          if self.vehicle_texts else "")
                # end whatever the vehicle may still hold of the last try: PX4 refuses a new
                # MISSION_COUNT while its old transfer waits ("WPM: REJ. CMD: Busy") and drops
                # that transfer on OPERATION_CANCELLED
                self._send("MISSION_ACK", {"target_system": self.sysid, "target_component": 1,
                                           "type": _MISSION_OPERATION_CANCELLED, "mission_type": 0})
                self._start_upload()
            else:
                self._finish(False, f"{self.mission.vehicle}: {out.message}", False)
        elif self.phase == "verify":
            if not out.ok:
                if out.code in TRANSIENT_CODES and self.verify_attempt < self.settings.attempts:
                    self.retries += 1
                    self._start_verify()
                else:
                    self._finish(False, f"{self.mission.vehicle}: read-back failed: "
                                 f"{out.message}", False)
                return
            assert t.items is not None
            try:
                diff = _compare(self.mission.items, t.items, self.mission.autopilot)
            except Exception as exc:  # noqa: BLE001 - report, never crash the whole fleet
                diff = f"read-back could not be compared: {type(exc).__name__}: {exc}"
            if diff is None:
                self._finish(True, None, True)
                return
            acked = self.upload_outcome is not None and self.upload_outcome.ok
            if self.attempt < self.settings.attempts:
                self.retries += 1
                self._start_upload()
                return
            why = ("vehicle acknowledged but read-back differs" if acked
                   else "final ACK lost and read-back differs")
            self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}): {why}: {diff}",
                         False)


def job_on_link(mission: Mission, link: Link, *, settings: TransferSettings | None = None,
                verify: bool = True, heartbeat_timeout_s: float = 10.0, sink: EventSink | None = None,
                progress: Progress | None = None, progress_key: Any = None) -> UploadJob:
    """An ``UploadJob`` wired to a real link and the monotonic clock. Its events go to the
    link's sink (under the link's label, where it has one)."""
    sysid = mission.sysid
    return UploadJob(mission, now=time.monotonic, send=lambda n, f: link.send(sysid, n, **f),
                     own_sysid=link.source_system, settings=settings, verify=verify,
                     heartbeat_timeout_s=heartbeat_timeout_s,
                     sink=sink if sink is not None else link.sink, progress=progress,
                     connection=link.connection, why_silent=link.silence_reason,
                     progress_key=progress_key)


def _unfinished(j: UploadJob) -> UploadResult:
    return j.result or UploadResult(j.mission.vehicle, j.sysid, False, len(j.mission.items), j.retries,
                                    time.monotonic() - j.started, False,
                                    f"{j.mission.vehicle}: upload did not finish")


def run_jobs(groups: Sequence[tuple[Link, Sequence[Any]]]) -> None:
    """Drive step machines over their links; on Ctrl-C end the unfinished upload jobs with what
    they left on the vehicle, then let the interrupt go on."""
    try:
        drive(groups)
    except KeyboardInterrupt:
        for _, steps in groups:
            for s in steps:
                if isinstance(s, UploadJob):
                    s.interrupt()
        raise


def upload_fleet(missions: Sequence[Mission], connections: str | Mapping[int, str], *,
                 signing_key: bytes | None = None, sink: EventSink | None = None,
                 heartbeat_timeout_s: float = 10.0, verify: bool = True,
                 progress: Progress | None = None,
                 settings: TransferSettings | None = None,
                 labels: Mapping[str, str] | None = None) -> list[UploadResult]:
    """Upload every mission at once; one ``UploadResult`` per mission, in the same order.

    ``connections`` is one connection string for all vehicles (routed by sysid) or a
    mapping vehicle name (or sysid) -> connection string (vehicles with equal strings share one
    link; a sysid is unique within its link). ``labels`` (vehicle name -> link label, see
    ``operations.link_labels``) labels the links, for runs whose sysids repeat.
    ``progress(sysid, text)`` is called from the calling thread, as things happen.
    Never raises for a vehicle's failure: it is in that vehicle's result.
    """
    from .link import LinkPool

    with LinkPool(signing_key=signing_key, sink=sink) as pool:
        for m in missions if labels else ():
            conn = connection_for(connections, m.vehicle, m.sysid)
            if conn is not None and m.vehicle in labels:
                pool.label(conn, labels[m.vehicle])
        return upload_with_pool(pool, missions, connections, heartbeat_timeout_s=heartbeat_timeout_s,
                                verify=verify, progress=progress, settings=settings)


def connection_for(connections: str | Mapping[Any, str], vehicle: str, sysid: int) -> str | None:
    """The connection string of one vehicle: the one string for all, else the mapping's entry
    for its name, else for its sysid (sysids are unique only within a link; names always are)."""
    if isinstance(connections, str):
        return connections
    conn = connections.get(vehicle)
    return conn if conn is not None else connections.get(sysid)


def upload_with_pool(pool: Any, missions: Sequence[Mission], connections: str | Mapping[Any, str], *,
                     heartbeat_timeout_s: float = 10.0, verify: bool = True,
                     progress: Progress | None = None,
                     settings: TransferSettings | None = None,
                     progress_by_name: bool = False) -> list[UploadResult]:
    """``upload_fleet`` over the links of a ``link.LinkPool`` (kept open for what follows).
    ``connections`` maps vehicle names (or sysids) to connection strings. ``progress`` hears
    ``(sysid, text)``, or ``(vehicle name, text)`` with ``progress_by_name`` (a sysid names a
    vehicle only within its link)."""
    settings = settings or TransferSettings()
    results: dict[str, UploadResult] = {}
    groups: dict[int, tuple[Link, dict[int, UploadJob]]] = {}
    jobs: list[UploadJob] = []
    for m in missions:
        conn = connection_for(connections, m.vehicle, m.sysid)
        if conn is None:
            results[m.vehicle] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, 0.0, False,
                                              f"{m.vehicle}: no connection given for sysid {m.sysid}")
            continue
        try:
            link = pool.get(conn)
        except LinkError as exc:
            results[m.vehicle] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, 0.0, False,
                                              f"{m.vehicle}: {exc}")
            continue
        on_link = groups.setdefault(id(link), (link, {}))[1]
        if m.sysid in on_link:
            raise TransferError(f"two missions for sysid {m.sysid} on {conn} ({on_link[m.sysid].mission.vehicle}"
                                f" and {m.vehicle}): one mission per vehicle, sysids unique per link")
        job = job_on_link(m, link, settings=settings, verify=verify,
                          heartbeat_timeout_s=heartbeat_timeout_s, progress=progress,
                          progress_key=m.vehicle if progress_by_name else None)
        on_link[m.sysid] = job
        jobs.append(job)
    run_groups = [(link, list(by_sysid.values())) for link, by_sysid in groups.values()]
    try:
        run_jobs(run_groups)
    except KeyboardInterrupt as exc:
        for j in jobs:
            results[j.mission.vehicle] = _unfinished(j)
        raise UploadInterrupted([results[m.vehicle] for m in missions if m.vehicle in results]) from exc
    for j in jobs:
        results[j.mission.vehicle] = _unfinished(j)
    return [results[m.vehicle] for m in missions]


class UploadInterrupted(KeyboardInterrupt):
    """Ctrl-C during an upload; ``results`` says per vehicle what was done and what may be partial."""

    def __init__(self, results: list[UploadResult]):
        super().__init__("interrupted")
        self.results = results


def upload_on_link(link: Link | Mapping[int, Link], missions: Sequence[Mission], *,
                   verify: bool = True, heartbeat_timeout_s: float = 10.0,
                   progress: Progress | None = None,
                   settings: TransferSettings | None = None) -> list[UploadResult]:
    """Upload ``missions`` over links that are already open, in the calling thread.

    ``link`` is one link for every vehicle, or a mapping vehicle name (or sysid) -> link. Same
    contract as ``upload_fleet``; the links stay open. Events go to each link's sink.
    """
    links = {m.vehicle: link if isinstance(link, Link) else link.get(m.vehicle) or link[m.sysid]
             for m in missions}
    return upload_with_pool(_OpenLinks(links), missions, {name: name for name in links},
                            heartbeat_timeout_s=heartbeat_timeout_s, verify=verify, progress=progress,
                            settings=settings)


class _OpenLinks:
    """Links already open, by vehicle name, in the shape of a ``LinkPool`` (``get``)."""

    def __init__(self, links: Mapping[str, Link]):
        self._links = links

    def get(self, name: str) -> Link:
        return self._links[name]


def detect_autopilots(pool: Any, connections: str | Mapping[Any, str], vehicles: Sequence[tuple[str, int]], *,
                      heartbeat_timeout_s: float = 10.0) -> dict[str, str | LinkError]:
    """Every vehicle's autopilot from its HEARTBEAT, all at once: for each (name, sysid), name ->
    autopilot name, or the LinkError saying why not (a silent vehicle fails alone, after its own
    timeout)."""
    out: dict[str, str | LinkError] = {}
    groups: dict[int, tuple[Link, list[HeartbeatWait]]] = {}
    waits: list[tuple[str, HeartbeatWait]] = []
    for name, sysid in vehicles:
        conn = connection_for(connections, name, sysid)
        if conn is None:
            out[name] = LinkError(f"no connection given for {name} (sysid {sysid})")
            continue
        try:
            link = pool.get(conn)
        except LinkError as exc:
            out[name] = exc
            continue
        w = HeartbeatWait(sysid, now=time.monotonic, timeout_s=heartbeat_timeout_s,
                          connection=link.connection, why_silent=link.silence_reason)
        groups.setdefault(id(link), (link, []))[1].append(w)
        waits.append((name, w))
    drive(list(groups.values()))
    for name, w in waits:
        out[name] = w.autopilot if w.autopilot is not None else LinkError(w.error or "no heartbeat")
    return out


# ---------------------------------------------------------------------- single vehicle


def _run_one(link: Link, transfer: Any, sysid: int, sink: EventSink, phase: str) -> TransferOutcome:
    transfer.start()
    while not transfer.done:
        d = transfer.deadline
        wait = 0.05 if d is None else min(max(d - time.monotonic(), 0.0), 0.05)
        for fr in link.recv(wait):
            if fr.sysid != sysid:
                continue
            if fr.msg_name == "MISSION_ACK":
                sink.event("mission_ack", _ack_payload(fr.fields, sysid, f"sysid {sysid}", phase))
            transfer.handle(fr.msg_name, fr.fields)
        transfer.tick()
    assert transfer.result is not None
    return transfer.result


def _one_vehicle(connection: str, sysid: int, signing_key: bytes | None,
                 sink: EventSink | None, heartbeat_timeout_s: float
                 ) -> tuple[Link, str, EventSink]:
    sink = sink or NullSink()
    link = Link.open(connection, signing_key=signing_key, sink=sink)
    try:
        autopilot = link.wait_heartbeat(sysid, heartbeat_timeout_s)
    except BaseException:
        link.close()
        raise
    return link, autopilot, sink


def detect_autopilot(connection: str, sysid: int, *, signing_key: bytes | None = None,
                     sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0) -> str:
    """'ardupilot' | 'px4' (or 'generic' / 'unknown(N)') from the vehicle's HEARTBEAT."""
    link, autopilot, _ = _one_vehicle(connection, sysid, signing_key, sink, heartbeat_timeout_s)
    link.close()
    return autopilot


def _transfer_with_retries(connection: str, sysid: int, kind: type, phase: str, *,
                           signing_key: bytes | None, sink: EventSink | None, heartbeat_timeout_s: float,
                           settings: TransferSettings | None) -> tuple[Any, str]:
    """Run one download or clear on its own link, again while the failure is transient;
    returns the finished transfer and the autopilot named by the vehicle's HEARTBEAT."""
    s = settings or TransferSettings()
    link, autopilot, sink = _one_vehicle(connection, sysid, signing_key, sink, heartbeat_timeout_s)
    try:
        last: TransferOutcome | None = None
        for _ in range(s.attempts):
            t = kind(target_sysid=sysid, now=time.monotonic,
                     send=lambda n, f: link.send(sysid, n, **f),
                     timeout_s=s.timeout_s, item_timeout_s=s.item_timeout_s,
                     retries=s.retries, own_sysid=link.source_system)
            last = _run_one(link, t, sysid, sink, phase)
            if last.ok:
                return t, autopilot
            if last.code not in TRANSIENT_CODES:
                break
        assert last is not None
        raise TransferError(last.message)
    finally:
        link.close()


def download_mission(connection: str, sysid: int, *, signing_key: bytes | None = None,
                     sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0,
                     settings: TransferSettings | None = None) -> list[MissionItem]:
    """The mission stored on vehicle ``sysid`` (raises LinkError / TransferError)."""
    return download_with_autopilot(connection, sysid, signing_key=signing_key, sink=sink,
                                   heartbeat_timeout_s=heartbeat_timeout_s, settings=settings)[1]


def download_with_autopilot(connection: str, sysid: int, *, signing_key: bytes | None = None,
                            sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0,
                            settings: TransferSettings | None = None) -> tuple[str, list[MissionItem]]:
    """(autopilot from the HEARTBEAT, mission items) of vehicle ``sysid``, over one link."""
    t, autopilot = _transfer_with_retries(connection, sysid, DownloadTransfer, "download",
                                          signing_key=signing_key, sink=sink,
                                          heartbeat_timeout_s=heartbeat_timeout_s, settings=settings)
    assert t.items is not None
    return autopilot, t.items


def clear_mission(connection: str, sysid: int, *, signing_key: bytes | None = None,
                  sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0,
                  settings: TransferSettings | None = None) -> None:
    """Empty vehicle ``sysid``'s mission (raises LinkError / TransferError)."""
    _transfer_with_retries(connection, sysid, ClearTransfer, "clear", signing_key=signing_key,
                           sink=sink, heartbeat_timeout_s=heartbeat_timeout_s, settings=settings)
