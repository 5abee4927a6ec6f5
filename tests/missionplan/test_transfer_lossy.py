"""The upload and download state machines against a scripted lossy vehicle, on a fake clock.

The vehicle here is a few lines of script (not sitl.mock_vehicle): it re-requests after
250 ms, NACKs out-of-sequence items like ArduPilot or ignores them like PX4, and the network
between it and the transfer drops, duplicates and delays messages from a seeded rng. The
property: an upload that ends in SUCCESS left exactly our items on the vehicle, and an
ACK_LOST always asks for verification.
"""

from __future__ import annotations

import heapq
import random

import pytest

from missionplan.vehicles.transfer import DownloadTransfer, UploadTransfer, item_from_fields
from missionplan.types import MissionItem


def make_items(n: int, seed: int) -> tuple[MissionItem, ...]:
    rng = random.Random(seed)
    return tuple(MissionItem(seq=i, frame=3, command=rng.choice([16, 17, 19, 22]),
                             current=int(i == 0), autocontinue=1, param1=float(rng.randint(0, 9)),
                             param2=0.0, param3=0.0, param4=0.0,
                             x=rng.randint(-900_000_000, 900_000_000),
                             y=rng.randint(-1_800_000_000, 1_800_000_000),
                             z=float(rng.randint(5, 120))) for i in range(n))


class Net:
    """Both directions, with seeded loss, duplication and random delay."""

    def __init__(self, seed: int, loss: float, dup: float = 0.05):
        self.rng = random.Random(seed)
        self.loss, self.dup = loss, dup
        self.t = 0.0
        self.q: list[tuple[float, int, str, str, dict]] = []
        self.n = 0

    def now(self) -> float:
        return self.t

    def put(self, to: str, name: str, fields: dict) -> None:
        copies = 0 if self.rng.random() < self.loss else (2 if self.rng.random() < self.dup else 1)
        for _ in range(copies):
            self.n += 1
            heapq.heappush(self.q, (self.t + self.rng.uniform(0.001, 0.03), self.n, to, name,
                                    dict(fields)))


class Vehicle:
    def __init__(self, net: Net, profile: str):
        self.net, self.profile = net, profile
        self.stored: list[MissionItem] = []
        self.incoming: list[MissionItem] | None = None
        self.count = 0
        self.deadline: float | None = None
        self.tries = 0

    def _send(self, name: str, **f) -> None:
        f.setdefault("target_system", 255)
        f.setdefault("mission_type", 0)
        self.net.put("gcs", name, f)

    def _request(self) -> None:
        name = "MISSION_REQUEST" if self.profile == "ardupilot" else "MISSION_REQUEST_INT"
        self._send(name, seq=len(self.incoming))
        self.deadline = self.net.t + 0.25

    def handle(self, name: str, f: dict) -> None:
        if name == "MISSION_COUNT":
            self.count = f["count"]
            self.incoming = []
            self.tries = 0
            if self.profile == "ardupilot":
                self.stored = []           # ArduPilot truncates on COUNT
            self._request()
        elif name == "MISSION_ITEM_INT":
            if self.incoming is None or f["seq"] != len(self.incoming):
                if self.profile == "ardupilot":
                    self._send("MISSION_ACK", type=13)
                return
            self.incoming.append(item_from_fields(f))
            self.tries = 0
            if len(self.incoming) == self.count:
                self.stored, self.incoming, self.deadline = self.incoming, None, None
                self._send("MISSION_ACK", type=0)
            else:
                self._request()
        elif name == "MISSION_REQUEST_LIST":
            self._send("MISSION_COUNT", count=len(self.stored))
        elif name == "MISSION_REQUEST_INT":
            if f["seq"] < len(self.stored):
                it = self.stored[f["seq"]]
                self._send("MISSION_ITEM_INT", **{k: v for k, v in it.__dict__.items()})

    def tick(self) -> None:
        if self.deadline is not None and self.net.t >= self.deadline and self.incoming is not None:
            self.tries += 1
            if self.tries > 8:
                self.incoming, self.deadline = None, None   # the vehicle gives up
            else:
                self._request()


def run(transfer, net: Net, vehicle: Vehicle, limit_s: float = 120.0) -> None:
    transfer.start()
    while not transfer.done and net.t < limit_s:
        due = [transfer.deadline or limit_s, vehicle.deadline or limit_s,
               net.q[0][0] if net.q else limit_s]
        net.t = max(net.t, min(due))
        while net.q and net.q[0][0] <= net.t:
            _, _, to, name, f = heapq.heappop(net.q)
            if to == "gcs":
                transfer.handle(name, f)
            else:
                vehicle.handle(name, f)
        vehicle.tick()
        transfer.tick()
    assert transfer.done, "transfer never finished"


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
@pytest.mark.parametrize("loss", [0.0, 0.1, 0.2, 0.3])
def test_success_means_the_vehicle_holds_our_items(profile, loss):
    outcomes: dict[str, int] = {}
    for seed in range(60):
        net = Net(seed, loss)
        veh = Vehicle(net, profile)
        veh.stored = list(make_items(3, seed + 1000))      # an old mission
        items = make_items(8, seed)
        t = UploadTransfer(items, target_sysid=1, now=net.now,
                           send=lambda n, f: net.put("veh", n, f))
        run(t, net, veh)
        outcomes[t.result.code] = outcomes.get(t.result.code, 0) + 1
        if t.result.ok:
            assert veh.stored == list(items), f"seed {seed}: SUCCESS but vehicle differs"
        if t.result.code == "ACK_LOST":
            assert t.result.needs_verification and not t.result.ok, f"seed {seed}"
            d = DownloadTransfer(target_sysid=1, now=net.now,
                                 send=lambda n, f: net.put("veh", n, f))
            run(d, net, veh)
            if d.result.ok:
                assert (d.items == list(items)) == (veh.stored == list(items)), f"seed {seed}"
    if loss <= 0.1:
        assert outcomes.get("SUCCESS", 0) + outcomes.get("ACK_LOST", 0) == 60, outcomes
    assert outcomes.get("SUCCESS", 0) >= 30, outcomes


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_download_returns_exactly_what_the_vehicle_holds(loss):
    for seed in range(40):
        net = Net(seed, loss)
        veh = Vehicle(net, "px4")
        veh.stored = list(make_items(seed % 7, seed))
        d = DownloadTransfer(target_sysid=1, now=net.now, send=lambda n, f: net.put("veh", n, f))
        run(d, net, veh)
        if d.result.ok:
            assert d.items == veh.stored, f"seed {seed}"
        else:
            assert d.result.code == "TIMEOUT" and loss > 0, f"seed {seed}: {d.result}"


@pytest.mark.parametrize("loss", [0.0, 0.2])
@pytest.mark.parametrize("window", [2, 4])
def test_a_windowed_download_returns_exactly_what_the_vehicle_holds(loss, window):
    """Several requests in flight (ArduPilot's read-back): lost, duplicated and reordered items
    still give the vehicle's mission in order, and never a success with an item missing."""
    asked_ahead = 0
    for seed in range(40):
        net = Net(seed, loss)
        veh = Vehicle(net, "ardupilot")
        veh.stored = list(make_items(seed % 9, seed))
        holder: list[DownloadTransfer] = []
        ahead = []

        def send(n, f, net=net, holder=holder, ahead=ahead):
            if n == "MISSION_REQUEST_INT" and holder[0].count:
                got = round(holder[0].progress * (holder[0].count + 1)) - 1
                ahead.append(f["seq"] - got)      # how far past the items in hand it asks
            net.put("veh", n, f)
        d = DownloadTransfer(target_sysid=1, now=net.now, send=send, window=window)
        holder.append(d)
        run(d, net, veh)
        assert max(ahead, default=0) <= window - 1 + window, (seed, ahead)
        asked_ahead += any(a >= 1 for a in ahead)
        if d.result.ok:
            assert d.items == veh.stored, f"seed {seed}"
        else:
            assert d.result.code == "TIMEOUT" and loss > 0, f"seed {seed}: {d.result}"
    assert asked_ahead > 0    # requests went out before the items below them had arrived


def test_a_download_window_below_one_is_refused():
    with pytest.raises(ValueError, match="window must be >= 1"):
        DownloadTransfer(target_sysid=1, now=lambda: 0.0, send=lambda n, f: None, window=0)
