"""Fixtures shared by the planner tests."""

import pytest


def _mixed_fleet(models, name="v"):
    """A FleetSpec of cameras ``(altitude_m, pitch_deg)`` and acoustic sensors ``('ear',
    max_range_m)``, named ``<name><i>``, 250 vehicles per link (``l0``, ``l1``, ...)."""
    from missionplan.planning.fleet import DEFAULT_CAMERA, parse_fleet

    vehicles = []
    for i, (a, b) in enumerate(models):
        v = {"name": f"{name}{i}", "sysid": i % 250 + 1, "link": f"l{i // 250}"}
        if a == "ear":
            v.update(altitude_m=5.0, acoustic={"min_range_m": 5.0, "max_range_m": b})
        else:
            v.update(altitude_m=a, camera=dict(DEFAULT_CAMERA, pitch_deg=b))
        vehicles.append(v)
    return parse_fleet({"vehicle": vehicles}, "<test fleet>")


@pytest.fixture
def mixed_fleet():
    """The builder of a mixed camera / acoustic fleet (see ``_mixed_fleet``)."""
    return _mixed_fleet


def _one_message_mcap(path, *, metadata=None, schema="acme.Telemetry", schema_data=b'{"type":"object"}',
                      topic="/acme", data=b'{"a":1}'):
    """An MCAP file of one message, written with the mcap library's writer (not ours);
    ``metadata``: a (name, {key: value}) record or None. Returns ``path``."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        if metadata is not None:
            w.add_metadata(*metadata)
        sid = w.register_schema(schema, "jsonschema", schema_data)
        cid = w.register_channel(topic, "json", sid)
        w.add_message(cid, log_time=1, data=data, publish_time=1)
        w.finish()
    return path


@pytest.fixture
def one_message_mcap():
    """The writer of a one-message MCAP file (see ``_one_message_mcap``)."""
    return _one_message_mcap
