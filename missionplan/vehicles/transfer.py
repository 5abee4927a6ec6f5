"""The MAVLink mission protocol, ground-station side, as pure state machines.

Why it is over 600 lines, kept whole: upload, download and clear share one ``_Transfer``
base (timers, retries, ACK handling) and read best side by side; a third of the file is the
protocol's rules written out below.

No sockets and no clock of its own: a transfer is fed the messages of one vehicle with
``handle(msg_name, fields)`` and the passing of time with ``tick()``; it reads the time
from an injected ``now()`` (seconds) and talks through an injected ``send(msg_name,
fields)``. The driver (``missionplan.vehicles.upload``) owns the link and the loop, so a fleet of
transfers runs side by side in one thread and tests drive the same code with a fake clock.

Each transfer is a ``Step`` plus small handlers. It ends exactly once, with a
``TransferOutcome`` whose ``code`` is a ``Code`` name:

* ``SUCCESS`` -- the vehicle acknowledged (upload, clear) or we received every item
  (download).
* ``ACK_LOST`` -- every item was sent but the final MISSION_ACK never came (or the vehicle,
  given the last item again, refused it with INVALID_SEQUENCE or ERROR as ArduPilot does
  once it has finished):
  the mission may well be on the vehicle, so ``needs_verification`` is set and the caller
  decides by reading the mission back. It is never a success by itself.
* ``TIMEOUT`` / ``PROTOCOL_ERROR`` -- the vehicle went silent, or broke the protocol.
* a MAV_MISSION_RESULT name (``NO_SPACE``, ``DENIED``, ``INVALID_PARAM5_X``, ...) -- the
  vehicle refused; the message says in words what that means.
* a validation code (``EMPTY_MISSION``, ``SEQUENCE_GAP``, ``CURRENT_INVALID``,
  ``MISSION_TYPE_MISMATCH``, ``FRAME_INVALID``, ``ITEM_INVALID``) -- the items were refused
  before anything was sent.

Protocol choices (see DESIGN.md "MAVLink missions"):

* MISSION_REQUEST (legacy, what ArduPilot sends) and MISSION_REQUEST_INT are both answered
  with MISSION_ITEM_INT.
* Only the newest request is answered: a request for a lower seq than one already seen is
  stale (reordered or delayed) and ignored, and a second request for the item just sent
  that arrives within ``item_timeout_s / 2`` is a duplicate of the first and ignored.
* An INVALID_SEQUENCE ACK in the middle of an upload is not fatal: ArduPilot sends it for a
  duplicated item and carries on.
* NO_SPACE in answer to MISSION_COUNT is retried every ``no_space_retry_s`` for up to
  ``no_space_patience_s``: ArduPilot answers NO_SPACE for about 2 s after boot.
* Timeouts: ``timeout_s`` (1.5 s, the spec's default) for MISSION_COUNT, the final ACK, the
  download's count and clear; ``item_timeout_s`` (0.25 s) between items. ``retries``
  resends without progress at any one step, then TIMEOUT. The vehicle's own re-requests are
  answered without using up that budget (but are counted in ``retries`` of the outcome).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from ..types import MissionItem
from .mavlink_names import MAV_MISSION_RESULT, MISSION_RESULT_TEXT

__all__ = [
    "Step",
    "Code",
    "TransferOutcome",
    "UploadTransfer",
    "DownloadTransfer",
    "ClearTransfer",
    "validate_items",
    "ack_message",
    "MAV_MISSION_RESULT",
]

# MAV_FRAME values a mission item may use.
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
_LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})
_MISSION_FRAME = 2
_VALID_FRAMES = _GLOBAL_FRAMES | _LOCAL_FRAMES | {_MISSION_FRAME}

_MAV_COMP_ID_AUTOPILOT1 = 1


def ack_message(ack_type: int) -> tuple[str, str]:
    """(code name, plain words) for a MAV_MISSION_RESULT value, unknown values included."""
    name = MAV_MISSION_RESULT.get(int(ack_type))
    if name is None:
        return "ERROR", f"the vehicle answered with unknown MAV_MISSION_RESULT {int(ack_type)}"
    return name, MISSION_RESULT_TEXT[name]


class Step(enum.Enum):
    IDLE = "idle"
    SEND_COUNT = "send_count"              # upload: COUNT sent, waiting for the first request
    NO_SPACE_WAIT = "no_space_wait"        # upload: NO_SPACE after COUNT, waiting to retry
    SEND_ITEMS = "send_items"              # upload: answering requests
    WAIT_FINAL_ACK = "wait_final_ack"      # upload: last item sent, waiting for the ACK
    REQUEST_LIST = "request_list"          # download: REQUEST_LIST sent, waiting for COUNT
    REQUEST_ITEMS = "request_items"        # download: requesting items one by one
    CLEAR = "clear"                        # clear: CLEAR_ALL sent, waiting for the ACK
    DONE = "done"


#: What a transfer ends with (``TransferOutcome.code`` is a member's name): our own outcomes,
#: the validation before the first send, then every MAV_MISSION_RESULT refusal of the vehicle
#: under its name in ``mavlink_names.MAV_MISSION_RESULT`` (ERROR, UNSUPPORTED_FRAME, ...).
_OWN_CODES = ("SUCCESS", "ACK_LOST", "TIMEOUT", "PROTOCOL_ERROR", "CANCELLED",
              "EMPTY_MISSION", "SEQUENCE_GAP", "CURRENT_INVALID", "MISSION_TYPE_MISMATCH",
              "FRAME_INVALID", "ITEM_INVALID")
Code = enum.Enum("Code", [(name, name) for name in _OWN_CODES
                          + tuple(r for r in MAV_MISSION_RESULT.values() if r != "ACCEPTED")],
                 module=__name__)


# Codes after which trying the whole transfer again can help.
TRANSIENT_CODES = frozenset({"TIMEOUT", "PROTOCOL_ERROR", "ACK_LOST", "INVALID_SEQUENCE",
                             "ERROR", "OPERATION_CANCELLED"})


@dataclass(frozen=True)
class TransferOutcome:
    ok: bool
    code: str                    # a Code name
    message: str                 # one line, names the vehicle
    retries: int                 # messages we sent again (timeouts and re-requests)
    needs_verification: bool = False
    acks: tuple[str, ...] = ()   # every MISSION_ACK type seen, in order


Send = Callable[[str, dict[str, Any]], None]
Now = Callable[[], float]


def validate_items(items: Sequence[MissionItem], mission_type: int = 0) -> tuple[str, str] | None:
    """(code, message) for the first reason these items cannot be uploaded, else None. A
    mission (type 0) has exactly one current item; fence (1) and rally (2) items need none (their
    own rules are ``vehicles.fence.check_fence``, checked when they are built)."""
    if len(items) == 0:
        return "EMPTY_MISSION", "the mission has no items (use clear to empty a vehicle)"
    if len(items) > 65535:
        return "ITEM_INVALID", f"the mission has {len(items)} items, MAVLink allows 65535"
    for i, it in enumerate(items):
        if it.seq != i:
            return "SEQUENCE_GAP", f"item {i} has seq {it.seq}; seqs must run 0..{len(items) - 1}"
    currents = [it.seq for it in items if it.current]
    if len(currents) != 1 and mission_type == 0:          # fence and rally items have no current
        return "CURRENT_INVALID", (f"exactly one item must be current, found {len(currents)}"
                                   + (f" (seqs {currents[:5]})" if currents else ""))
    for it in items:
        if it.mission_type != mission_type:
            return "MISSION_TYPE_MISMATCH", (f"item {it.seq} has mission_type {it.mission_type},"
                                             f" the transfer is mission_type {mission_type}")
        if it.frame not in _VALID_FRAMES:
            return "FRAME_INVALID", f"item {it.seq} has unknown MAV_FRAME {it.frame}"
        if not 0 <= it.command <= 65535:
            return "ITEM_INVALID", f"item {it.seq} has command {it.command} outside 0..65535"
        if it.autocontinue not in (0, 1) or it.current not in (0, 1):
            return "ITEM_INVALID", f"item {it.seq} has current/autocontinue not 0 or 1"
        for name in ("param1", "param2", "param3", "param4"):
            v = getattr(it, name)
            if math.isinf(v):
                return "ITEM_INVALID", f"item {it.seq} has {name} = {v}"
        if not math.isfinite(it.z):
            return "ITEM_INVALID", f"item {it.seq} has z = {it.z}"
        if not (-2**31 <= it.x < 2**31 and -2**31 <= it.y < 2**31):
            return "ITEM_INVALID", f"item {it.seq} has x/y outside int32"
        if it.frame in _GLOBAL_FRAMES and not (it.x == 0 and it.y == 0):
            if abs(it.x) > 900_000_000:
                return "ITEM_INVALID", f"item {it.seq} has latitude {it.x / 1e7} deg outside +-90"
            if abs(it.y) > 1_800_000_000:
                return "ITEM_INVALID", f"item {it.seq} has longitude {it.y / 1e7} deg outside +-180"
    return None


def _item_fields(it: MissionItem, target_sysid: int, target_compid: int) -> dict[str, Any]:
    return {
        "target_system": target_sysid, "target_component": target_compid,
        "seq": it.seq, "frame": it.frame, "command": it.command, "current": it.current,
        "autocontinue": it.autocontinue, "param1": float(it.param1),
        "param2": float(it.param2), "param3": float(it.param3), "param4": float(it.param4),
        "x": int(it.x), "y": int(it.y), "z": float(it.z), "mission_type": it.mission_type,
    }


def item_from_fields(fields: Mapping[str, Any], *, legacy: bool = False) -> MissionItem:
    """A MissionItem from a decoded MISSION_ITEM_INT (or legacy float MISSION_ITEM)."""
    x, y = fields["x"], fields["y"]
    if legacy:
        x, y = int(round(float(x) * 1e7)), int(round(float(y) * 1e7))
    return MissionItem(
        seq=int(fields["seq"]), frame=int(fields["frame"]), command=int(fields["command"]),
        current=int(fields["current"]), autocontinue=int(fields["autocontinue"]),
        param1=float(fields["param1"]), param2=float(fields["param2"]),
        param3=float(fields["param3"]), param4=float(fields["param4"]),
        x=int(x), y=int(y), z=float(fields["z"]),
        mission_type=int(fields.get("mission_type", 0) or 0),
    )


class _Transfer:
    """What every transfer shares: step, deadline, retry budget, one outcome."""

    kind = "transfer"

    def __init__(self, *, target_sysid: int, target_compid: int, now: Now, send: Send,
                 timeout_s: float, item_timeout_s: float, retries: int, mission_type: int,
                 own_sysid: int | None = None):
        if timeout_s <= 0 or item_timeout_s <= 0:
            raise ValueError("timeout_s and item_timeout_s must be > 0")
        if retries < 0:
            raise ValueError("retries must be >= 0")
        self.target_sysid = int(target_sysid)
        self.target_compid = int(target_compid)
        self.mission_type = int(mission_type)
        self.own_sysid = own_sysid
        self._now = now
        self._send_fn = send
        self.timeout_s = float(timeout_s)
        self.item_timeout_s = float(item_timeout_s)
        self.max_retries = int(retries)
        self.step = Step.IDLE
        self.result: TransferOutcome | None = None
        self.retries = 0              # resends of any kind, for the report
        self._step_retries = 0        # timeouts without progress at the current step
        self._deadline: float | None = None
        self.acks: list[str] = []
        self.ignored = 0              # stray, stale, duplicate or mistyped messages
        self.started_at: float | None = None

    # -- driver API
    @property
    def done(self) -> bool:
        return self.step is Step.DONE

    @property
    def deadline(self) -> float | None:
        """When tick() next has something to do (None when done)."""
        return None if self.done else self._deadline

    def tick(self) -> None:
        if self.done or self._deadline is None:
            return
        if self._now() >= self._deadline:
            self._on_timeout()

    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if self.done or self.step is Step.IDLE:
            return
        if not self._addressed_to_us(fields):
            self.ignored += 1
            return
        if int(fields.get("mission_type", 0) or 0) != self.mission_type and msg_name in (
                "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT",
                "MISSION_ITEM_INT", "MISSION_ITEM"):
            self.ignored += 1
            return
        handler = getattr(self, "_on_" + msg_name.lower(), None)
        if handler is None:
            self.ignored += 1
            return
        handler(fields)

    def cancel(self) -> None:
        """Stop the transfer and tell the vehicle (MISSION_ACK OPERATION_CANCELLED)."""
        if self.done or self.step is Step.IDLE:
            return
        self._send("MISSION_ACK", type=15)
        self._finish(False, "CANCELLED", f"{self.kind} for sysid {self.target_sysid} cancelled")

    # -- helpers
    def _addressed_to_us(self, fields: Mapping[str, Any]) -> bool:
        if self.own_sysid is None:
            return True
        target = fields.get("target_system")
        return target is None or int(target) in (0, self.own_sysid)

    def _send(self, msg_name: str, **fields: Any) -> None:
        base = {"target_system": self.target_sysid, "target_component": self.target_compid}
        base.update(fields)
        if "mission_type" not in base:
            base["mission_type"] = self.mission_type
        self._send_fn(msg_name, base)

    def _arm(self, seconds: float) -> None:
        self._deadline = self._now() + seconds

    def _progress(self) -> None:
        self._step_retries = 0

    def _finish(self, ok: bool, code: str, message: str, *, needs_verification: bool = False
                ) -> None:
        if self.done:
            return
        self.step = Step.DONE
        self._deadline = None
        self.result = TransferOutcome(ok=ok, code=code, message=" ".join(message.split()),
                                      retries=self.retries,
                                      needs_verification=needs_verification,
                                      acks=tuple(self.acks))

    def _retry_or_give_up(self, what: str) -> bool:
        """Count one timeout; False (and finished with TIMEOUT) when the budget is spent."""
        if self._step_retries >= self.max_retries:
            self._finish(False, "TIMEOUT",
                         f"{self.kind} to sysid {self.target_sysid} timed out: no answer to "
                         f"{what} after {self.max_retries + 1} tries")
            return False
        self._step_retries += 1
        self.retries += 1
        return True

    def _on_timeout(self) -> None:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def _fail_ack(self, ack_type: int, where: str) -> None:
        code, text = ack_message(ack_type)
        self._finish(False, code,
                     f"{self.kind} to sysid {self.target_sysid} refused {where}: "
                     f"MISSION_ACK {code} ({text})")


class UploadTransfer(_Transfer):
    """Send ``items`` to a vehicle: COUNT, answer requests with ITEM_INT, wait for the ACK."""

    kind = "upload"

    def __init__(self, items: Sequence[MissionItem], *, target_sysid: int,
                 target_compid: int = _MAV_COMP_ID_AUTOPILOT1, now: Now, send: Send,
                 timeout_s: float = 1.5, item_timeout_s: float = 0.25, retries: int = 5,
                 mission_type: int = 0, own_sysid: int | None = None,
                 no_space_retry_s: float = 0.5, no_space_patience_s: float = 4.0):
        super().__init__(target_sysid=target_sysid, target_compid=target_compid, now=now,
                         send=send, timeout_s=timeout_s, item_timeout_s=item_timeout_s,
                         retries=retries, mission_type=mission_type, own_sysid=own_sysid)
        self.items = tuple(items)
        self.no_space_retry_s = float(no_space_retry_s)
        self.no_space_patience_s = float(no_space_patience_s)
        self._newest_request = -1          # highest seq requested so far
        self._last_sent_seq = -1
        self._last_sent_at = -math.inf
        self._requests_of_newest = 0
        self._no_space_since: float | None = None
        self._final_resent = False
        self.items_sent = 0                # distinct items the vehicle asked for

    @property
    def progress(self) -> float:
        """Fraction done, the final ACK counting as one more step."""
        n = len(self.items)
        if self.done and self.result is not None and self.result.ok:
            return 1.0
        return max(0, self._newest_request + 1) / (n + 1) if n else 0.0

    def start(self) -> None:
        if self.step is not Step.IDLE:
            return
        self.started_at = self._now()
        problem = validate_items(self.items, self.mission_type)
        if problem is not None:
            code, text = problem
            self._finish(False, code, f"upload to sysid {self.target_sysid} not started: {text}")
            return
        self.step = Step.SEND_COUNT
        self._send_count()

    def _send_count(self) -> None:
        self._send("MISSION_COUNT", count=len(self.items))
        self._arm(self.timeout_s)

    def _send_item(self, seq: int) -> None:
        fields = _item_fields(self.items[seq], self.target_sysid, self.target_compid)
        self._send_fn("MISSION_ITEM_INT", fields)
        self._last_sent_seq = seq
        self._last_sent_at = self._now()
        last = seq == len(self.items) - 1
        if last:
            self.step = Step.WAIT_FINAL_ACK
        self._arm(self.timeout_s if last else self.item_timeout_s)

    # -- handlers
    def _on_mission_request_int(self, fields: Mapping[str, Any]) -> None:
        self._on_request(int(fields["seq"]))

    def _on_mission_request(self, fields: Mapping[str, Any]) -> None:
        self._on_request(int(fields["seq"]))   # legacy request, answered with ITEM_INT too

    def _on_request(self, seq: int) -> None:
        n = len(self.items)
        if self.step is Step.NO_SPACE_WAIT:
            # The vehicle has room after all: carry on from its request.
            self.step = Step.SEND_COUNT
        if seq < 0 or seq >= n or seq < self._newest_request:
            self.ignored += 1              # out of range, or stale (older than the newest)
            return
        now = self._now()
        if seq == self._newest_request:
            if seq == self._last_sent_seq and now - self._last_sent_at < self.item_timeout_s / 2:
                self.ignored += 1          # the same request twice (duplicated on the way)
                return
            self._requests_of_newest += 1
            if self._requests_of_newest > 4 * (self.max_retries + 1):
                self._finish(False, "PROTOCOL_ERROR",
                             f"upload to sysid {self.target_sysid} failed: item {seq} requested "
                             f"{self._requests_of_newest} times")
                return
            self.retries += 1
            if self.step is Step.WAIT_FINAL_ACK:
                self._final_resent = True
        else:
            self._newest_request = seq
            self._requests_of_newest = 1
            self.items_sent += 1
            self._progress()
            if self.step is not Step.WAIT_FINAL_ACK:
                self.step = Step.SEND_ITEMS
        self._send_item(seq)

    def _on_mission_ack(self, fields: Mapping[str, Any]) -> None:
        ack_type = int(fields["type"])
        name, _ = ack_message(ack_type)
        self.acks.append(name)
        n = len(self.items)
        if name == "ACCEPTED":
            if self.step is Step.WAIT_FINAL_ACK:
                self._finish(True, "SUCCESS",
                             f"upload to sysid {self.target_sysid}: {n} items accepted")
            elif self.step in (Step.SEND_COUNT, Step.NO_SPACE_WAIT) and self._newest_request < 0:
                # An ACCEPTED before any request: a late echo of an earlier transfer.
                self.ignored += 1
            else:
                self._finish(False, "PROTOCOL_ERROR",
                             f"upload to sysid {self.target_sysid} failed: vehicle acknowledged "
                             f"after {self._newest_request + 1} of {n} items")
            return
        if name == "NO_SPACE" and self.step in (Step.SEND_COUNT, Step.NO_SPACE_WAIT) \
                and self._newest_request < 0:
            now = self._now()
            if self._no_space_since is None:
                self._no_space_since = now
            if now - self._no_space_since < self.no_space_patience_s:
                self.step = Step.NO_SPACE_WAIT
                self._arm(self.no_space_retry_s)
                return
            self._finish(False, "NO_SPACE",
                         f"upload to sysid {self.target_sysid} refused: MISSION_ACK NO_SPACE for "
                         f"{n} items, still after {now - self._no_space_since:.1f} s "
                         f"({MISSION_RESULT_TEXT['NO_SPACE']})")
            return
        if name in ("INVALID_SEQUENCE", "ERROR") and self.step is Step.WAIT_FINAL_ACK \
                and self._final_resent:
            # The last item sent again after the vehicle finished: ArduPilot refuses it
            # (INVALID_SEQUENCE or ERROR, as it is no longer receiving). The mission may
            # well be complete on the vehicle: only a read-back can tell.
            self._finish(False, "ACK_LOST",
                         f"upload to sysid {self.target_sysid}: final MISSION_ACK lost, "
                         f"vehicle answered {name} to the last item sent again; "
                         f"read-back needed", needs_verification=True)
            return
        if name == "INVALID_SEQUENCE":
            self.ignored += 1              # a duplicated item NACKed: the vehicle carries on
            return
        where = (f"MISSION_COUNT ({n} items)" if self._newest_request < 0
                 else f"at item {self._last_sent_seq} of {n}")
        self._fail_ack(ack_type, where)

    # -- timeouts
    def _on_timeout(self) -> None:
        if self.step is Step.NO_SPACE_WAIT:
            self.step = Step.SEND_COUNT
            self.retries += 1
            self._send_count()
            return
        if self.step is Step.SEND_COUNT:
            if self._retry_or_give_up("MISSION_COUNT"):
                self._send_count()
            return
        if self.step is Step.SEND_ITEMS:
            if self._retry_or_give_up(f"item {self._last_sent_seq}"):
                self._send_item(self._last_sent_seq)
            return
        if self.step is Step.WAIT_FINAL_ACK:
            if self._step_retries >= self.max_retries:
                self._finish(False, "ACK_LOST",
                             f"upload to sysid {self.target_sysid}: all {len(self.items)} items "
                             f"sent but no final MISSION_ACK after {self.max_retries + 1} tries; "
                             f"read-back needed", needs_verification=True)
                return
            self._step_retries += 1
            self.retries += 1
            self._final_resent = True
            self._send_item(self._last_sent_seq)


class DownloadTransfer(_Transfer):
    """Read a vehicle's mission: REQUEST_LIST, COUNT, REQUEST_INT per item, ACK.

    ``window`` requests may be in flight at once (1: one by one, as the protocol's diagram).
    ArduPilot answers each MISSION_REQUEST_INT on its own (measured on ArduCopter 4.7 SITL), so
    its read-back asks a few ahead; PX4 takes only the next seq and ends the transfer with an
    ERROR on any other, so it is read one by one. An item may arrive in any order; a timeout
    asks again for the missing ones among those requested, lowest first."""

    kind = "download"

    def __init__(self, *, target_sysid: int, target_compid: int = _MAV_COMP_ID_AUTOPILOT1,
                 now: Now, send: Send, timeout_s: float = 1.5, item_timeout_s: float = 0.25,
                 retries: int = 5, mission_type: int = 0, own_sysid: int | None = None,
                 window: int = 1):
        super().__init__(target_sysid=target_sysid, target_compid=target_compid, now=now,
                         send=send, timeout_s=timeout_s, item_timeout_s=item_timeout_s,
                         retries=retries, mission_type=mission_type, own_sysid=own_sysid)
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.count: int | None = None
        self._got: dict[int, MissionItem] = {}
        self._asked = 0                          # seqs 0 .. _asked - 1 have been requested
        self.items: list[MissionItem] | None = None   # set when done and ok

    @property
    def progress(self) -> float:
        if self.count is None:
            return 0.0
        return (len(self._got) + 1) / (self.count + 1)

    def _missing(self) -> int:
        """The lowest seq not received yet."""
        seq = 0
        while seq in self._got:
            seq += 1
        return seq

    def start(self) -> None:
        if self.step is not Step.IDLE:
            return
        self.started_at = self._now()
        self.step = Step.REQUEST_LIST
        self._send_list()

    def _send_list(self) -> None:
        self._send("MISSION_REQUEST_LIST")
        self._arm(self.timeout_s)

    def _request(self, seq: int) -> None:
        self._send("MISSION_REQUEST_INT", seq=seq)
        self._asked = max(self._asked, seq + 1)
        self._arm(self.item_timeout_s)

    def _complete(self) -> None:
        self._send("MISSION_ACK", type=0)
        assert self.count is not None
        self.items = [self._got[i] for i in range(self.count)]
        self._finish(True, "SUCCESS",
                     f"download from sysid {self.target_sysid}: {len(self.items)} items")

    def _on_mission_count(self, fields: Mapping[str, Any]) -> None:
        count = int(fields["count"])
        if self.step is Step.REQUEST_LIST:
            self.count = count
            self._progress()
            if count == 0:
                self._complete()
                return
            self.step = Step.REQUEST_ITEMS
            for seq in range(min(self.window, count)):
                self._request(seq)
        elif self.count is not None and count != self.count:
            self._finish(False, "PROTOCOL_ERROR",
                         f"download from sysid {self.target_sysid} failed: count changed from "
                         f"{self.count} to {count} during the transfer")
        else:
            self.ignored += 1              # our REQUEST_LIST answered twice

    def _on_mission_item_int(self, fields: Mapping[str, Any]) -> None:
        self._on_item(fields, legacy=False)

    def _on_mission_item(self, fields: Mapping[str, Any]) -> None:
        self._on_item(fields, legacy=True)

    def _on_item(self, fields: Mapping[str, Any], *, legacy: bool) -> None:
        seq = int(fields["seq"])
        if self.step is not Step.REQUEST_ITEMS or not 0 <= seq < self._asked or seq in self._got:
            self.ignored += 1              # duplicate, stale or not asked for
            return
        try:
            item = item_from_fields(fields, legacy=legacy)
        except (KeyError, TypeError, ValueError):
            self.ignored += 1
            return
        self._got[seq] = item
        self._progress()
        assert self.count is not None
        if len(self._got) == self.count:
            self._complete()
        elif self._asked < self.count:
            self._request(self._asked)     # keep the window full
        else:
            self._arm(self.item_timeout_s)

    def _on_mission_ack(self, fields: Mapping[str, Any]) -> None:
        ack_type = int(fields["type"])
        name, _ = ack_message(ack_type)
        self.acks.append(name)
        if name in ("ACCEPTED", "INVALID_SEQUENCE"):
            self.ignored += 1              # echoes of an earlier upload, not about this download
            return
        where = ("MISSION_REQUEST_LIST" if self.count is None
                 else f"at item {self._missing()} of {self.count}")
        self._fail_ack(ack_type, where)

    def _on_timeout(self) -> None:
        if self.step is Step.REQUEST_LIST:
            if self._retry_or_give_up("MISSION_REQUEST_LIST"):
                self._send_list()
        elif self.step is Step.REQUEST_ITEMS:
            lowest = self._missing()
            if self._retry_or_give_up(f"MISSION_REQUEST_INT {lowest}"):
                again = [q for q in range(lowest, self._asked) if q not in self._got][:self.window]
                for seq in again:
                    self._request(seq)


class ClearTransfer(_Transfer):
    """Empty a vehicle's mission: CLEAR_ALL, wait for the ACK."""

    kind = "clear"

    def __init__(self, *, target_sysid: int, target_compid: int = _MAV_COMP_ID_AUTOPILOT1,
                 now: Now, send: Send, timeout_s: float = 1.5, item_timeout_s: float = 0.25,
                 retries: int = 5, mission_type: int = 0, own_sysid: int | None = None):
        super().__init__(target_sysid=target_sysid, target_compid=target_compid, now=now,
                         send=send, timeout_s=timeout_s, item_timeout_s=item_timeout_s,
                         retries=retries, mission_type=mission_type, own_sysid=own_sysid)

    def start(self) -> None:
        if self.step is not Step.IDLE:
            return
        self.started_at = self._now()
        self.step = Step.CLEAR
        self._send_clear()

    def _send_clear(self) -> None:
        self._send("MISSION_CLEAR_ALL")
        self._arm(self.timeout_s)

    def _on_mission_ack(self, fields: Mapping[str, Any]) -> None:
        ack_type = int(fields["type"])
        name, _ = ack_message(ack_type)
        self.acks.append(name)
        if name == "ACCEPTED":
            self._finish(True, "SUCCESS", f"clear of sysid {self.target_sysid}: accepted")
        else:
            self._fail_ack(ack_type, "MISSION_CLEAR_ALL")

    def _on_timeout(self) -> None:
        if self._retry_or_give_up("MISSION_CLEAR_ALL"):
            self._send_clear()
