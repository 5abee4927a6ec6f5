"""A swarm's vehicles can stream less: every telemetry period times a scale."""

import time

import pytest

from missionplan.vehicles.link import Link
from sitl.errors import SimConfigError
from sitl.mock_vehicle import MockVehicle


def _position_rate_hz(scale: float, seconds: float = 2.0) -> float:
    v = MockVehicle(1, telemetry_period_scale=scale).start()
    try:
        with Link.open(v.connection_string) as link:
            end, n, t0 = time.monotonic() + seconds, 0, None
            while time.monotonic() < end:
                for fr in link.recv(0.05):
                    if fr.msg_name == "GLOBAL_POSITION_INT":
                        t0 = t0 or time.monotonic()
                        n += 1
            return n / seconds
    finally:
        v.stop()


@pytest.mark.slow
def test_scaled_streams_send_fewer_positions():
    full, fifth = _position_rate_hz(1.0), _position_rate_hz(5.0)
    assert full >= 3 * fifth and fifth >= 0.5, (full, fifth)
    with pytest.raises(SimConfigError, match="telemetry_period_scale"):
        MockVehicle(1, telemetry_period_scale=0)
