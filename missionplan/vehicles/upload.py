"""Mission transfer over real links: a whole fleet at once, plus download and clear.

The runners here are the façade's (``operations.GroundStation``), not an API of their own:
``upload_missions`` takes the run's vehicles over the links of a ``link.LinkPool`` (one ``Link``
per distinct connection string) and runs one select loop over all of them in the calling thread
(``missionplan.vehicles.driver``). Every vehicle is an
``UploadJob`` -- a step machine (heartbeat -> upload -> read-back -> done) around the pure
transfers of ``missionplan.vehicles.transfer``, fed messages and an injected clock, so tests drive it
with a fake clock -- and the loop feeds each job the frames of its sysid and ticks its
timers, so a slow or dead vehicle never holds the others up. ``detect_autopilots`` reads every
vehicle's HEARTBEAT the same way, all at once, each with its own timeout.

Ctrl-C during an upload ends every unfinished job with what it left on the vehicle
(unchanged, possibly partial, or sent but not verified) and raises ``UploadInterrupted``
carrying every vehicle's result.

Every upload is verified by downloading the mission back and comparing it with
``readback.compare_readback`` (per autopilot profile); a mission's fence and rally points
(``Mission.fence``/``.rally``, mission_type 1/2) follow it in the same job, verified the same
way (``fence.compare_fence_readback``; an empty list is sent as a clear of that type). A vehicle is reported ``ok`` only
when its read-back matches (or, with ``verify=False``, when it acknowledged with
ACCEPTED). A lost final ACK is never taken as success: the read-back decides.

Timeouts and retries follow the mission protocol (1.5 s, 5 retries); on TIMEOUT or a
protocol error the whole transfer is tried again, up to ``attempts`` times.

Events to the sink: ``mission_ack`` for every MISSION_ACK received, ``upload_result`` per
vehicle, ``transfer`` when a transfer ends; frames go through the link.
"""

from __future__ import annotations

import enum
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

from ..errors import LinkError, TransferError
from .driver import drive
from .flight import StatusTextChunks
from .link import Link, autopilot_name, mavlink
from .transfer import (TRANSIENT_CODES, ClearTransfer, DownloadTransfer, TransferOutcome,
                       UploadTransfer)
from ..run import RunVehicle
from ..types import EventSink, Mission, MissionItem, NullSink, UploadResult

__all__ = ["format_result", "TransferSettings", "UploadJob", "UploadStep", "HeartbeatWait", "HeartbeatStep",
           "UploadInterrupted"]

Progress = Callable[[Any, str], None]        # (what the job was told names its vehicle, text)


@dataclass(frozen=True)
class TransferSettings:
    timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5
    attempts: int = 3               # whole-transfer tries after TIMEOUT / protocol errors
    no_space_patience_s: float = 4.0


READBACK_WINDOW = {"ardupilot": 4}     # item requests in flight during a read-back


def _compare(sent: Sequence[MissionItem], received: Sequence[MissionItem], autopilot: str,
             mission_type: int = 0) -> str | None:
    from .fence import compare_fence_readback
    from .readback import compare_readback
    return compare_readback(sent, received, autopilot) if mission_type == 0 else compare_fence_readback(sent, received)


def format_result(r: UploadResult) -> str:
    """The one result line per vehicle, as the CLI prints it."""
    head = f"{r.vehicle} sysid {r.sysid}: "
    extra = "".join(f" + {n} {what}" for n, what in ((r.fence_items, "fence"), (r.rally_items, "rally"))
                    if n is not None)
    stats = (f"{r.items} item{'' if r.items == 1 else 's'}{extra}, {r.retries} "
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


class HeartbeatStep(enum.Enum):
    """Where a ``HeartbeatWait`` is."""

    WAITING = "waiting"
    HEARD = "heard"                  # ``autopilot`` is set
    FAILED = "failed"                # ``error`` is set


class UploadStep(enum.Enum):
    """Where an ``UploadJob`` is (its ``phase``; events carry the value)."""

    HEARTBEAT = "heartbeat"          # waiting for the vehicle's HEARTBEAT
    UPLOAD = "upload"                # an upload transfer runs
    VERIFY = "verify"                # a download of what the vehicle stored runs
    DONE = "done"                    # ``result`` is set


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
        self.step = HeartbeatStep.WAITING
        self.autopilot: str | None = None
        self.error: str | None = None

    @property
    def done(self) -> bool:
        return self.step is not HeartbeatStep.WAITING

    def deadline(self) -> float:
        return self.started + self.timeout_s

    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if msg_name == "HEARTBEAT" and not self.done:
            self.autopilot = _heartbeat_autopilot(fields)
            if self.autopilot is not None:
                self.step = HeartbeatStep.HEARD

    def tick(self) -> None:
        if not self.done and self.now() >= self.started + self.timeout_s:
            self.fail(no_heartbeat_message(self.sysid, self.connection, self.timeout_s,
                                           self.why_silent))

    def fail(self, message: str) -> None:
        if not self.done:
            self.error = message
            self.step = HeartbeatStep.FAILED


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
        self._recorded = type(self.sink) is not NullSink   # else no event payloads are built
        self.progress = progress
        self.progress_key = mission.sysid if progress_key is None else progress_key
        self.connection = connection
        self.why_silent = why_silent
        self.phase = UploadStep.HEARTBEAT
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
        self.parts = [(0, tuple(mission.items))] + [       # (mission_type, items), in order
            (mt, tuple(items)) for mt, items in ((1, mission.fence), (2, mission.rally)) if items is not None]
        self.part = 0

    @property
    def sysid(self) -> int:
        return self.mission.sysid

    @property
    def done(self) -> bool:
        return self.result is not None

    def deadline(self) -> float:
        if self.phase is UploadStep.HEARTBEAT:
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
        if name == "MISSION_COUNT" and self.phase is UploadStep.UPLOAD:
            self.items_sent_ever = True
        self._send_fn(name, fields)

    def _new(self, cls: type, **kw: Any) -> Any:
        s = self.settings
        t = cls(target_sysid=self.sysid, now=self.now, send=self._send,
                timeout_s=s.timeout_s, item_timeout_s=s.item_timeout_s, retries=s.retries,
                own_sysid=self.own_sysid, **kw)
        t.start()
        return t

    @property
    def _what(self) -> str:     # the part being sent, for messages
        return ("", "fence ", "rally ")[self.parts[self.part][0]]

    def _start_upload(self) -> None:
        self.phase = UploadStep.UPLOAD
        self.attempt += 1
        mission_type, items = self.parts[self.part]
        if items:
            self.transfer = self._new(UploadTransfer, items=items, mission_type=mission_type,
                                      no_space_patience_s=self.settings.no_space_patience_s)
        else:                           # an empty fence / rally list: clear that type
            self.transfer = self._new(ClearTransfer, mission_type=mission_type)
        self._say(f"uploading {len(items)} {self._what}items"
                  + (f" (attempt {self.attempt}{self._why_again})" if self.attempt > 1 else ""))
        self._after_step()

    def _start_verify(self) -> None:
        self.phase = UploadStep.VERIFY
        self.verify_attempt += 1
        # ArduPilot answers each item request on its own: a few in flight (PX4: one by one)
        self.transfer = self._new(DownloadTransfer, mission_type=self.parts[self.part][0],
                                  window=READBACK_WINDOW.get(self.autopilot or "", 1))
        self._say(f"reading back{' the ' + self._what.strip() if self._what else ''}")
        self._after_step()

    def _next_part(self) -> bool:
        """Start the next part (fence, rally) after a verified one; False when none is left."""
        if self.part + 1 >= len(self.parts):
            return False
        self.part, self.attempt, self.verify_attempt = self.part + 1, 0, 0
        self._start_upload()
        return True

    def _finish(self, ok: bool, error: str | None, verified: bool, *, interrupted: bool = False) -> None:
        if self.done:
            return
        if not ok and error is not None and self.vehicle_texts and not interrupted:
            error = f"{error} (the vehicle said: {self._texts()})"
        t = self.transfer
        if t is not None and not t.done:
            t.cancel()
        self.transfer = None
        self.phase = UploadStep.DONE
        self.result = UploadResult(
            vehicle=self.mission.vehicle, sysid=self.sysid, ok=ok,
            items=len(self.mission.items), retries=self.retries,
            elapsed_s=self.now() - self.started, verified=verified,
            error=None if ok else " ".join(str(error).split()),
            fence_items=None if self.mission.fence is None else len(self.mission.fence),
            rally_items=None if self.mission.rally is None else len(self.mission.rally))
        if self._recorded:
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
        if self.items_sent_ever and self.phase is UploadStep.UPLOAD:
            why = "interrupted during upload: the vehicle's mission may now be partial"
        elif self.phase is UploadStep.VERIFY:
            why = "interrupted while reading back: the mission was sent but is not verified"
        else:
            why = "interrupted before upload: the vehicle's mission is unchanged"
        self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}): {why}", False, interrupted=True)

    # -- driving
    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if self.done:
            return
        if msg_name == "MISSION_ACK" and self._recorded:
            self.sink.event("mission_ack", _ack_payload(fields, self.sysid, self.mission.vehicle,
                                                         self.phase.value))
        if msg_name == "STATUSTEXT" and self.phase is not UploadStep.HEARTBEAT:
            text, more = self._chunks.add(fields)
            if more and self.vehicle_texts and text.startswith(self.vehicle_texts[-1]):
                self.vehicle_texts.pop()          # the rest of a long text, in a second chunk
            if text and not text.startswith(_READINESS_TEXTS) and text not in self.vehicle_texts[-_TEXTS_KEPT:]:
                self.vehicle_texts.append(text)
        if self.phase is UploadStep.HEARTBEAT:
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
        if self.phase is UploadStep.HEARTBEAT:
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
            if self.progress is not None and self.phase is UploadStep.UPLOAD \
                    and isinstance(t, UploadTransfer):
                n = len(t.items)
                self._say(f"uploading {self._what}{min(n, t.items_sent)}/{n}")
            return
        out: TransferOutcome = t.result
        self.retries += out.retries
        if self._recorded:
            self.sink.event("transfer", {"vehicle": self.mission.vehicle, "sysid": self.sysid,
                                         "phase": self.phase.value, "ok": out.ok, "code": out.code,
                                         "message": out.message, "retries": out.retries,
                                         "mission_type": self.parts[self.part][0]})
        if self.phase is UploadStep.UPLOAD:
            self.upload_outcome = out
            if out.ok or out.needs_verification:
                if self.verify or out.needs_verification:
                    self.verify_attempt = 0
                    self._start_verify()
                elif not self._next_part():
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
                                           "type": _MISSION_OPERATION_CANCELLED,
                                           "mission_type": self.parts[self.part][0]})
                self._start_upload()
            else:
                self._finish(False, f"{self.mission.vehicle}: {self._what}{out.message}", False)
        elif self.phase is UploadStep.VERIFY:
            if not out.ok:
                if out.code in TRANSIENT_CODES and self.verify_attempt < self.settings.attempts:
                    self.retries += 1
                    self._start_verify()
                else:
                    self._finish(False, f"{self.mission.vehicle}: {self._what}read-back failed: "
                                 f"{out.message}", False)
                return
            assert t.items is not None
            mission_type, sent = self.parts[self.part]
            try:
                diff = _compare(sent, t.items, self.mission.autopilot, mission_type)
            except Exception as exc:  # noqa: BLE001 - report, never crash the whole fleet
                diff = f"read-back could not be compared: {type(exc).__name__}: {exc}"
            if diff is None:
                if not self._next_part():
                    self._finish(True, None, True)
                return
            acked = self.upload_outcome is not None and self.upload_outcome.ok
            if self.attempt < self.settings.attempts:
                self.retries += 1
                self._start_upload()
                return
            why = ("vehicle acknowledged but read-back differs" if acked
                   else "final ACK lost and read-back differs")
            self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}): {self._what}{why}: {diff}",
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


def upload_missions(pool: Any, missions: Sequence[tuple[RunVehicle, Mission]], *,
                    heartbeat_timeout_s: float = 10.0, verify: bool = True,
                    progress: Progress | None = None,
                    settings: TransferSettings | None = None) -> list[UploadResult]:
    """Upload every (vehicle of the run, its mission) at once over the links of a
    ``link.LinkPool`` (kept open for what follows); one ``UploadResult`` per mission, in the same
    order. ``progress`` hears ``(vehicle, text)`` from the calling thread, as things happen.
    Never raises for a vehicle's failure: it is in that vehicle's result. Ctrl-C raises
    ``UploadInterrupted`` with every vehicle's result so far."""
    settings = settings or TransferSettings()
    results: dict[str, UploadResult] = {}
    groups: dict[int, tuple[Link, dict[int, UploadJob]]] = {}
    jobs: list[UploadJob] = []
    for v, m in missions:
        if v.connection is None:
            results[m.vehicle] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, 0.0, False,
                                              f"{m.vehicle}: no connection given for sysid {m.sysid}")
            continue
        try:
            link = pool.get(v.connection)
        except LinkError as exc:
            results[m.vehicle] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, 0.0, False,
                                              f"{m.vehicle}: {exc}")
            continue
        on_link = groups.setdefault(id(link), (link, {}))[1]
        if m.sysid in on_link:
            raise TransferError(f"two missions for sysid {m.sysid} on {v.connection} "
                                f"({on_link[m.sysid].mission.vehicle} and {m.vehicle}): one mission per "
                                "vehicle, sysids unique per link")
        job = job_on_link(m, link, settings=settings, verify=verify,
                          heartbeat_timeout_s=heartbeat_timeout_s, progress=progress, progress_key=v)
        on_link[m.sysid] = job
        jobs.append(job)
    run_groups = [(link, list(by_sysid.values())) for link, by_sysid in groups.values()]
    try:
        run_jobs(run_groups)
    except KeyboardInterrupt as exc:
        for j in jobs:
            results[j.mission.vehicle] = _unfinished(j)
        raise UploadInterrupted([results[m.vehicle] for _, m in missions if m.vehicle in results]) from exc
    for j in jobs:
        results[j.mission.vehicle] = _unfinished(j)
    return [results[m.vehicle] for _, m in missions]


class UploadInterrupted(KeyboardInterrupt):
    """Ctrl-C during an upload; ``results`` says per vehicle what was done and what may be partial."""

    def __init__(self, results: list[UploadResult]):
        super().__init__("interrupted")
        self.results = results


def detect_autopilots(pool: Any, vehicles: Sequence[RunVehicle], *,
                      heartbeat_timeout_s: float = 10.0) -> dict[str, str | LinkError]:
    """Every vehicle's autopilot from its HEARTBEAT, all at once: vehicle name -> autopilot name,
    or the LinkError saying why not (a silent vehicle fails alone, after its own timeout)."""
    out: dict[str, str | LinkError] = {}
    groups: dict[int, tuple[Link, list[HeartbeatWait]]] = {}
    waits: list[tuple[str, HeartbeatWait]] = []
    for v in vehicles:
        if v.connection is None:
            out[v.name] = LinkError(f"no connection given for {v.name} (sysid {v.sysid})")
            continue
        try:
            link = pool.get(v.connection)
        except LinkError as exc:
            out[v.name] = exc
            continue
        w = HeartbeatWait(v.sysid, now=time.monotonic, timeout_s=heartbeat_timeout_s,
                          connection=link.connection, why_silent=link.silence_reason)
        groups.setdefault(id(link), (link, []))[1].append(w)
        waits.append((v.name, w))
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


def _transfer_with_retries(connection: str, sysid: int, kind: type, phase: str, *,
                           signing_key: bytes | None, sink: EventSink | None, heartbeat_timeout_s: float,
                           settings: TransferSettings | None, mission_type: int = 0) -> tuple[Any, str]:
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
                     retries=s.retries, own_sysid=link.source_system, mission_type=mission_type)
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
                            settings: TransferSettings | None = None,
                            mission_type: int = 0) -> tuple[str, list[MissionItem]]:
    """(autopilot from the HEARTBEAT, items of ``mission_type``) of vehicle ``sysid``, over one link."""
    t, autopilot = _transfer_with_retries(connection, sysid, DownloadTransfer, "download", signing_key=signing_key,
                                          sink=sink, heartbeat_timeout_s=heartbeat_timeout_s, settings=settings,
                                          mission_type=mission_type)
    assert t.items is not None
    return autopilot, t.items


def clear_mission(connection: str, sysid: int, *, signing_key: bytes | None = None,
                  sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0,
                  settings: TransferSettings | None = None, mission_type: int = 0) -> None:
    """Empty vehicle ``sysid``'s mission (``mission_type`` 1: fence, 2: rally) (LinkError / TransferError)."""
    _transfer_with_retries(connection, sysid, ClearTransfer, "clear", signing_key=signing_key, sink=sink,
                           heartbeat_timeout_s=heartbeat_timeout_s, settings=settings, mission_type=mission_type)
