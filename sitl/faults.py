"""Seeded link faults for the simulated vehicles: drop, duplicate, reorder, delay, NACK.

A :class:`FaultConfig` says what can go wrong; a :class:`FaultInjector` (one per vehicle)
makes the decisions. Faults act on whole MAVLink messages in both directions: ``rx`` is what
the vehicle receives from a ground station, ``tx`` what it sends.

Determinism: every decision comes from a ``random.Random`` stream seeded from
``(seed, salt, direction, message name)``, so the n-th MISSION_ITEM_INT the vehicle receives
meets the same fate in every run with the same seed, however many heartbeats or telemetry
messages happened to be interleaved with it (those draw from their own streams). ``salt``
separates the vehicles of a fleet that share one config (the fleet uses the sysid).

Decision order for one message (each a separate draw from the message's stream):

1. drop (``drop_rx`` / ``drop_tx``): the message is lost.
2. duplicate: the message is delivered twice.
3. reorder: the message is held back by ``REORDER_HOLD_S`` (wall clock) so that whatever is
   sent or received just after it overtakes it.
4. delay: each copy is delayed by a uniform draw from ``delay_s = (low, high)`` seconds.

``nack_item_prob`` makes the vehicle answer a received mission item with
``MAV_MISSION_ERROR`` (as a storage write failure would), ending that upload.
``lose_final_ack`` drops the first final ``MISSION_ACK(ACCEPTED)`` of every upload; what the
vehicle answers when the ground station then re-sends the last item is the profile's real
behaviour (see ``sitl.mock_vehicle``). ``only_msgs`` limits drop/duplicate/reorder/delay to
the named messages (e.g. :data:`MISSION_MESSAGES`).
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

from .errors import SimConfigError

#: The messages of the mission protocol (a handy value for ``FaultConfig.only_msgs``).
MISSION_MESSAGES: frozenset[str] = frozenset({
    "MISSION_COUNT", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ITEM",
    "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT", "MISSION_CURRENT", "MISSION_WRITE_PARTIAL_LIST",
})

#: How long (wall seconds) a reordered message is held back so the next one overtakes it.
REORDER_HOLD_S = 0.03


@dataclass(frozen=True)
class FaultConfig:
    """What can go wrong on a simulated vehicle's link. Probabilities are per message."""

    seed: int
    drop_rx: float = 0.0
    drop_tx: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: tuple[float, float] = (0.0, 0.0)
    nack_item_prob: float = 0.0
    lose_final_ack: bool = False
    only_msgs: frozenset[str] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise SimConfigError(f"FaultConfig.seed: must be an integer, got {self.seed!r}")
        for name in ("drop_rx", "drop_tx", "duplicate", "reorder", "nack_item_prob"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= float(p) <= 1.0):
                raise SimConfigError(f"FaultConfig.{name}: must be a probability in [0, 1], "
                                 f"got {p!r}")
        try:
            low_s, high_s = (float(v) for v in self.delay_s)
        except (TypeError, ValueError) as exc:
            raise SimConfigError(f"FaultConfig.delay_s: must be (low_s, high_s), "
                             f"got {self.delay_s!r}") from exc
        if not (math.isfinite(low_s) and math.isfinite(high_s) and 0.0 <= low_s <= high_s):
            raise SimConfigError(f"FaultConfig.delay_s: need 0 <= low_s <= high_s, "
                             f"got {self.delay_s!r}")
        object.__setattr__(self, "delay_s", (low_s, high_s))
        if self.only_msgs is not None:
            object.__setattr__(self, "only_msgs",
                               frozenset(str(m).upper() for m in self.only_msgs))

    def applies_to(self, msg_name: str) -> bool:
        """True when link faults may act on a message of this name."""
        return self.only_msgs is None or msg_name in self.only_msgs

    def replace(self, **changes) -> "FaultConfig":
        """A copy with some fields changed (e.g. another seed)."""
        return dataclasses.replace(self, **changes)

    @property
    def any_link_fault(self) -> bool:
        return (self.drop_rx > 0 or self.drop_tx > 0 or self.duplicate > 0 or self.reorder > 0
                or self.delay_s[1] > 0)


class FaultInjector:
    """Seeded fault decisions for one vehicle. ``None`` config means a perfect link.

    :meth:`plan` returns the delays (wall seconds) of the copies to deliver: ``()`` when the
    message is dropped, ``(0.0,)`` for a clean delivery, two entries for a duplicate.
    Counters of what was done are in :attr:`counts`.
    """

    def __init__(self, config: FaultConfig | None, salt: str = "") -> None:
        self.config = config
        self.salt = str(salt)
        self._streams: dict[tuple[str, str], random.Random] = {}
        self.counts: dict[str, int] = {
            "dropped_rx": 0, "dropped_tx": 0, "duplicated": 0, "reordered": 0,
            "delayed": 0, "nacked_items": 0, "final_acks_lost": 0,
        }

    def _stream(self, direction: str, name: str) -> random.Random:
        key = (direction, name)
        rng = self._streams.get(key)
        if rng is None:
            seed = self.config.seed if self.config is not None else 0
            # str seeds are hashed with SHA-512 by random.Random: stable across runs and
            # independent of PYTHONHASHSEED.
            rng = random.Random(f"{seed}/{self.salt}/{direction}/{name}")
            self._streams[key] = rng
        return rng

    def plan(self, direction: str, msg_name: str) -> tuple[float, ...]:
        """Delays of the copies of one message to deliver (``direction`` 'rx' or 'tx')."""
        cfg = self.config
        if cfg is None or not cfg.any_link_fault or not cfg.applies_to(msg_name):
            return (0.0,)
        rng = self._stream(direction, msg_name)
        # Always draw the same number of values per message so one decision never shifts
        # the stream for the next message.
        u_drop, u_dup, u_reorder = rng.random(), rng.random(), rng.random()
        u_delay = (rng.random(), rng.random())
        p_drop = cfg.drop_rx if direction == "rx" else cfg.drop_tx
        if u_drop < p_drop:
            self.counts["dropped_" + ("rx" if direction == "rx" else "tx")] += 1
            return ()
        copies = 2 if u_dup < cfg.duplicate else 1
        if copies == 2:
            self.counts["duplicated"] += 1
        hold_s = 0.0
        if u_reorder < cfg.reorder:
            hold_s = REORDER_HOLD_S
            self.counts["reordered"] += 1
        low_s, high_s = cfg.delay_s
        delays = []
        for i in range(copies):
            d = hold_s
            if high_s > 0:
                d += low_s + (high_s - low_s) * u_delay[i]
            delays.append(d)
        if high_s > 0:
            self.counts["delayed"] += copies
        return tuple(delays)

    def nack_item(self, seq: int) -> bool:
        """Should the vehicle NACK this received mission item (``nack_item_prob``)?"""
        cfg = self.config
        if cfg is None or cfg.nack_item_prob <= 0:
            return False
        if self._stream("item", "NACK").random() < cfg.nack_item_prob:
            self.counts["nacked_items"] += 1
            return True
        return False

    @property
    def lose_final_ack(self) -> bool:
        return self.config is not None and self.config.lose_final_ack
