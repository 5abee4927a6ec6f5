"""The driver's loop: what it does before it sleeps, what it reads, whom it ticks."""

from __future__ import annotations

import socket

import pytest

from missionplan.errors import LinkError
from missionplan.vehicles import driver
from missionplan.vehicles.link import Frame

pytestmark = pytest.mark.timeout(60)


class FakeLink:
    """A link over a socket pair: ``feed`` puts datagrams where select sees them."""

    def __init__(self, log: list):
        self.log = log
        self.heartbeat_fields: dict = {}
        self.ours, self.theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.ours.setblocking(False)
        self.queue: list[list[Frame]] = []
        self.broken = False

    def fileno(self) -> int:
        return self.ours.fileno()

    @property
    def pending(self) -> bool:
        return False

    def feed(self, *frames: Frame) -> None:
        self.queue.append(list(frames))
        self.theirs.send(b"x")

    def keepalive(self) -> None:
        self.log.append("keepalive")
        if self.broken:
            raise LinkError("link broke")

    def recv_ready(self, reads: int = 1) -> list[Frame]:
        self.log.append("read")
        self.ours.recv(16)
        return self.queue.pop(0)

    def close(self) -> None:
        self.ours.close()
        self.theirs.close()


class Machine:
    def __init__(self, sysid: int, *, now, wants: int, log: list):
        self.sysid, self.now, self.wants, self.log = sysid, now, wants, log
        self.heard: list[str] = []
        self.ticks = 0
        self.failed: str | None = None

    @property
    def done(self) -> bool:
        return len(self.heard) >= self.wants or self.failed is not None

    def handle(self, name, fields) -> None:
        self.heard.append(name)

    def tick(self) -> None:
        self.ticks += 1

    def deadline(self) -> float:
        return self.now() + 10.0

    def fail(self, message: str) -> None:
        self.failed = message


def _frame(sysid: int, name: str) -> Frame:
    return Frame(sysid, 1, name, {}, b"", 0, False)


def test_heartbeats_go_out_before_the_first_sleep_and_each_ready_link_is_read_once_a_pass(monkeypatch):
    log: list = []
    real_select = driver.select.select

    def select(r, w, x, timeout):
        log.append("select")
        return real_select(r, w, x, timeout)

    monkeypatch.setattr(driver.select, "select", select)
    link = FakeLink(log)
    m = Machine(3, now=lambda: 0.0, wants=2, log=log)
    link.feed(_frame(3, "MISSION_REQUEST"))
    link.feed(_frame(3, "MISSION_ACK"), _frame(9, "HEARTBEAT"))   # sysid 9: nobody's
    try:
        driver.drive([(link, [m])], max_wait_s=1.0)
    finally:
        link.close()
    assert log[:2] == ["keepalive", "select"]
    assert log.count("read") == 2 and log.index("read") < log.index("select", 2)
    assert m.heard == ["MISSION_REQUEST", "MISSION_ACK"]
    assert m.ticks >= 1                   # ticked again after it was handed frames


def test_a_link_that_breaks_fails_its_machines_alone():
    log: list = []
    bad, good = FakeLink(log), FakeLink(log)
    bad.broken = True
    a = Machine(1, now=lambda: 0.0, wants=1, log=log)
    b = Machine(2, now=lambda: 0.0, wants=1, log=log)
    good.feed(_frame(2, "HEARTBEAT"))
    try:
        driver.drive([(bad, [a]), (good, [b])], max_wait_s=1.0)
    finally:
        bad.close()
        good.close()
    assert a.failed == "link broke" and b.heard == ["HEARTBEAT"] and b.failed is None
