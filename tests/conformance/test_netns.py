"""The loopback-only network namespace the real SITL runs in (skipped where none can be made)."""

from __future__ import annotations

import socket

import pytest


def _interfaces_and_sitls_port() -> list[str]:
    names = sorted(name for _, name in socket.if_nameindex())
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("0.0.0.0", 5760))              # SITL's first port, on every address
        s.listen(1)
        socket.create_connection(("127.0.0.1", 5760), timeout=2.0).close()
    return names


def _fails() -> None:
    raise ValueError("inside the namespace")


def test_a_fresh_namespace_has_only_loopback_and_its_own_ports(sitl_tools):
    why = sitl_tools.netns_unavailable_reason()
    if why:
        pytest.skip(why)
    outside = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        outside.bind(("127.0.0.1", 0))
        outside.listen(1)
        port_outside = outside.getsockname()[1]
        names = sitl_tools.in_fresh_netns(_interfaces_and_sitls_port, timeout_s=30)
        # a port held out here is free in there, and loopback works in there
        inside_free = sitl_tools.in_fresh_netns(_bind_port, port_outside, timeout_s=30)
    finally:
        outside.close()
    assert names == ["lo"], names
    assert inside_free == port_outside


def _bind_port(port: int) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        return s.getsockname()[1]


def test_an_error_inside_comes_back_with_its_traceback(sitl_tools):
    why = sitl_tools.netns_unavailable_reason()
    if why:
        pytest.skip(why)
    with pytest.raises(AssertionError, match="ValueError: inside the namespace"):
        sitl_tools.in_fresh_netns(_fails, timeout_s=30)
