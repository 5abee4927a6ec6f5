"""Mission transfer over real links: a whole fleet at once, plus download and clear.

``upload_fleet`` opens one ``Link`` per distinct connection string and runs one select loop
over all of them in the calling thread. Every vehicle is a ``_Job`` -- a small state machine
(heartbeat -> upload -> read-back -> done) around the pure transfers of
``missionplan.transfer`` -- and the loop feeds each job the frames of its sysid and ticks its
timers, so a slow or dead vehicle never holds the others up.

Every upload is verified by downloading the mission back and comparing it with
``mission.compare_readback`` (per autopilot profile). A vehicle is reported ``ok`` only
when its read-back matches (or, with ``verify=False``, when it acknowledged with
ACCEPTED). A lost final ACK is never taken as success: the read-back decides.

Timeouts and retries follow the mission protocol (1.5 s, 5 retries); on TIMEOUT or a
protocol error the whole transfer is tried again, up to ``attempts`` times.

Events to the sink: ``mission_ack`` for every MISSION_ACK received, ``upload_result`` per
vehicle, ``transfer`` when a transfer ends; frames go through the link.
"""

from __future__ import annotations

import select
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Sequence

from .errors import LinkError, TransferError
from .link import Frame, Link
from .transfer import (TRANSIENT_CODES, ClearTransfer, DownloadTransfer, TransferOutcome,
                       UploadTransfer)
from .types import EventSink, Mission, MissionItem, NullSink, UploadResult

__all__ = ["upload_fleet", "upload_on_link", "download_mission", "clear_mission", "detect_autopilot",
           "format_result", "TransferSettings"]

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
    stats = f"{r.items} items, {r.retries} retries, {r.elapsed_s:.2f} s"
    if r.ok:
        return head + f"ok, {stats}, " + ("verified" if r.verified else "not verified")
    return head + f"FAILED, {stats}: {r.error}"


def _ack_payload(fr: Frame, vehicle: str, phase: str) -> dict[str, Any]:
    from .transfer import ack_message
    code, text = ack_message(int(fr.fields.get("type", 1)))
    return {"vehicle": vehicle, "sysid": fr.sysid, "compid": fr.compid, "phase": phase,
            "type": int(fr.fields.get("type", 1)), "result": code, "text": text,
            "mission_type": int(fr.fields.get("mission_type", 0) or 0)}


@dataclass
class _Job:
    """One vehicle's way through heartbeat -> upload -> verify -> done."""

    mission: Mission
    link: Link
    settings: TransferSettings
    verify: bool
    heartbeat_timeout_s: float
    sink: EventSink
    progress: Progress | None
    phase: str = "heartbeat"
    transfer: Any = None
    attempt: int = 0
    verify_attempt: int = 0
    retries: int = 0
    started: float = field(default_factory=time.monotonic)
    autopilot: str | None = None
    upload_outcome: TransferOutcome | None = None
    result: UploadResult | None = None
    _last_progress: str = ""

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
        return d if d is not None else time.monotonic()

    def _say(self, text: str) -> None:
        if self.progress is not None and text != self._last_progress:
            self._last_progress = text
            try:
                self.progress(self.sysid, text)
            except Exception:  # noqa: BLE001 - a progress display must not break the upload
                pass

    # -- transitions
    def _send(self, name: str, fields: dict[str, Any]) -> None:
        self.link.send(self.sysid, name, **fields)

    def _new(self, cls: type, **kw: Any) -> Any:
        s = self.settings
        t = cls(target_sysid=self.sysid, now=time.monotonic, send=self._send,
                timeout_s=s.timeout_s, item_timeout_s=s.item_timeout_s, retries=s.retries,
                own_sysid=self.link.source_system, **kw)
        t.start()
        return t

    def _start_upload(self) -> None:
        self.phase = "upload"
        self.attempt += 1
        self.transfer = self._new(UploadTransfer, items=self.mission.items,
                                  no_space_patience_s=self.settings.no_space_patience_s)
        self._say(f"uploading {len(self.mission.items)} items"
                  + (f" (attempt {self.attempt})" if self.attempt > 1 else ""))
        self._after_step()

    def _start_verify(self) -> None:
        self.phase = "verify"
        self.verify_attempt += 1
        self.transfer = self._new(DownloadTransfer)
        self._say("reading back")
        self._after_step()

    def _finish(self, ok: bool, error: str | None, verified: bool) -> None:
        if self.done:
            return
        t = self.transfer
        if t is not None and not t.done:
            t.cancel()
        self.transfer = None
        self.phase = "done"
        self.result = UploadResult(
            vehicle=self.mission.vehicle, sysid=self.sysid, ok=ok,
            items=len(self.mission.items), retries=self.retries,
            elapsed_s=time.monotonic() - self.started, verified=verified,
            error=None if ok else " ".join(str(error).split()))
        payload = asdict(self.result)
        payload["autopilot"] = self.autopilot
        payload["connection"] = self.link.connection
        payload["transfer_code"] = self.upload_outcome.code if self.upload_outcome else None
        self.sink.event("upload_result", payload)
        self._say(format_result(self.result))

    def fail_link(self, message: str) -> None:
        self._finish(False, message, False)

    # -- driving
    def handle(self, fr: Frame) -> None:
        if self.done:
            return
        if fr.msg_name == "MISSION_ACK":
            self.sink.event("mission_ack", _ack_payload(fr, self.mission.vehicle, self.phase))
        if self.phase == "heartbeat":
            self.tick()
            return
        self.transfer.handle(fr.msg_name, fr.fields)
        self._after_step()

    def tick(self) -> None:
        if self.done:
            return
        if self.phase == "heartbeat":
            hb = self.link.heartbeats.get(self.sysid)
            if hb is not None:
                self.autopilot = hb[0]
                want = self.mission.autopilot
                if self.autopilot in ("ardupilot", "px4") and want in ("ardupilot", "px4") \
                        and want != self.autopilot:
                    self._finish(False, f"{self.mission.vehicle} (sysid {self.sysid}) reports a "
                                 f"{self.autopilot} autopilot but its mission was built for "
                                 f"{want} (use --autopilot {self.autopilot})", False)
                    return
                self._start_upload()
            elif time.monotonic() >= self.started + self.heartbeat_timeout_s:
                self._finish(False, f"no heartbeat from sysid {self.sysid} on "
                             f"{self.link.connection} within {self.heartbeat_timeout_s:g} s",
                             False)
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
                self.retries += 1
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


def _run_links(groups: list[tuple[Link, list[_Job]]], stop: threading.Event) -> None:
    """One select loop over every link: feed each job its frames, tick its timers."""
    routes = [(link, {j.sysid: j for j in jobs}, jobs) for link, jobs in groups]
    live_groups = list(routes)
    while live_groups and not stop.is_set():
        waits = []
        for entry in list(live_groups):
            link, by_sysid, jobs = entry
            try:
                for j in jobs:
                    j.tick()
                live = [j for j in jobs if not j.done]
                if not live:
                    live_groups.remove(entry)
                    continue
                waits.append(min(j.deadline() for j in live))
            except LinkError as exc:
                _fail_group(jobs, exc)
                live_groups.remove(entry)
        if not live_groups:
            break
        wait = min(max(min(waits) - time.monotonic(), 0.0), 0.05)
        try:
            select.select([g[0] for g in live_groups], [], [], wait)
        except (OSError, ValueError):
            pass                          # a closed socket: its recv below says why
        for entry in list(live_groups):
            link, by_sysid, jobs = entry
            try:
                # recv(0) on every link also keeps its GCS heartbeat going.
                for fr in link.recv(0.0):
                    job = by_sysid.get(fr.sysid)
                    if job is not None:
                        job.handle(fr)
            except LinkError as exc:
                _fail_group(jobs, exc)
                live_groups.remove(entry)
    for _, _, jobs in routes:
        for j in jobs:
            j.fail_link(f"{j.mission.vehicle} (sysid {j.sysid}): upload stopped")


def _fail_group(jobs: list[_Job], exc: Exception) -> None:
    for j in jobs:
        j.fail_link(f"{j.mission.vehicle} (sysid {j.sysid}): {exc}")


def upload_fleet(missions: Sequence[Mission], connections: str | Mapping[int, str], *,
                 signing_key: bytes | None = None, sink: EventSink | None = None,
                 heartbeat_timeout_s: float = 10.0, verify: bool = True,
                 progress: Progress | None = None,
                 settings: TransferSettings | None = None) -> list[UploadResult]:
    """Upload every mission at once; one ``UploadResult`` per mission, in the same order.

    ``connections`` is one connection string for all vehicles (routed by sysid) or a
    mapping sysid -> connection string (vehicles with equal strings share one link).
    ``progress(sysid, text)`` is called from the calling thread, as things happen.
    Never raises for a vehicle's failure: it is in that vehicle's result.
    """
    sink = sink or NullSink()
    settings = settings or TransferSettings()
    sysids = [m.sysid for m in missions]
    dup = {s for s in sysids if sysids.count(s) > 1}
    if dup:
        raise TransferError(f"two missions for sysid {min(dup)}: one mission per vehicle")
    conn_of: dict[int, str | None] = {}
    for m in missions:
        if isinstance(connections, str):
            conn_of[m.sysid] = connections
        else:
            conn_of[m.sysid] = connections.get(m.sysid)
    results: dict[int, UploadResult] = {}
    groups: dict[str, list[Mission]] = {}
    for m in missions:
        c = conn_of[m.sysid]
        if c is None:
            results[m.sysid] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, 0.0,
                                            False, f"{m.vehicle}: no connection given for "
                                            f"sysid {m.sysid}")
            continue
        groups.setdefault(c, []).append(m)

    links: list[Link] = []
    all_jobs: list[_Job] = []
    groups_jobs: list[tuple[Link, list[_Job]]] = []
    try:
        for conn, ms in groups.items():
            try:
                link = Link.open(conn, signing_key=signing_key, sink=sink)
            except LinkError as exc:
                for m in ms:
                    results[m.sysid] = UploadResult(m.vehicle, m.sysid, False, len(m.items), 0,
                                                    0.0, False, f"{m.vehicle}: {exc}")
                continue
            links.append(link)
            jobs = [_Job(m, link, settings, verify, heartbeat_timeout_s, sink, progress)
                    for m in ms]
            all_jobs.extend(jobs)
            groups_jobs.append((link, jobs))
        _run_links(groups_jobs, threading.Event())
    finally:
        for link in links:
            link.close()
    for j in all_jobs:
        results[j.sysid] = j.result or UploadResult(
            j.mission.vehicle, j.sysid, False, len(j.mission.items), j.retries,
            time.monotonic() - j.started, False, f"{j.mission.vehicle}: upload did not finish")
    return [results[m.sysid] for m in missions]


def upload_on_link(link: Link | Mapping[int, Link], missions: Sequence[Mission], *,
                   verify: bool = True, heartbeat_timeout_s: float = 10.0,
                   progress: Progress | None = None,
                   settings: TransferSettings | None = None) -> list[UploadResult]:
    """Upload ``missions`` over links that are already open, in the calling thread.

    ``link`` is one link for every vehicle, or a mapping sysid -> link. Same contract as
    ``upload_fleet``; the links stay open. Events go to each link's sink.
    """
    settings = settings or TransferSettings()
    by_link: dict[int, tuple[Link, list[_Job]]] = {}
    jobs: list[_Job] = []
    for m in missions:
        lk = link if isinstance(link, Link) else link[m.sysid]
        job = _Job(m, lk, settings, verify, heartbeat_timeout_s, lk.sink, progress)
        by_link.setdefault(id(lk), (lk, []))[1].append(job)
        jobs.append(job)
    _run_links(list(by_link.values()), threading.Event())
    return [j.result or UploadResult(j.mission.vehicle, j.sysid, False, len(j.mission.items),
                                     j.retries, time.monotonic() - j.started, False,
                                     f"{j.mission.vehicle}: upload did not finish")
            for j in jobs]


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
                sink.event("mission_ack", _ack_payload(fr, f"sysid {sysid}", phase))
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
                           settings: TransferSettings | None) -> Any:
    """Run one download or clear on its own link, again while the failure is transient."""
    s = settings or TransferSettings()
    link, _, sink = _one_vehicle(connection, sysid, signing_key, sink, heartbeat_timeout_s)
    try:
        last: TransferOutcome | None = None
        for _ in range(s.attempts):
            t = kind(target_sysid=sysid, now=time.monotonic,
                     send=lambda n, f: link.send(sysid, n, **f),
                     timeout_s=s.timeout_s, item_timeout_s=s.item_timeout_s,
                     retries=s.retries, own_sysid=link.source_system)
            last = _run_one(link, t, sysid, sink, phase)
            if last.ok:
                return t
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
    t = _transfer_with_retries(connection, sysid, DownloadTransfer, "download", signing_key=signing_key,
                               sink=sink, heartbeat_timeout_s=heartbeat_timeout_s, settings=settings)
    assert t.items is not None
    return t.items


def clear_mission(connection: str, sysid: int, *, signing_key: bytes | None = None,
                  sink: EventSink | None = None, heartbeat_timeout_s: float = 10.0,
                  settings: TransferSettings | None = None) -> None:
    """Empty vehicle ``sysid``'s mission (raises LinkError / TransferError)."""
    _transfer_with_retries(connection, sysid, ClearTransfer, "clear", signing_key=signing_key,
                           sink=sink, heartbeat_timeout_s=heartbeat_timeout_s, settings=settings)
