"""The embedded Ray listens on loopback only (DESIGN §6), even when ``ray`` was imported before it started."""

import sys
from pathlib import Path

import pytest

LOOPBACK_HEX = {
    "0100007F",  # 127.0.0.1 in /proc/net/tcp
    "0000000000000000FFFF00000100007F",  # ::ffff:127.0.0.1 in /proc/net/tcp6
    "00000000000000000000000001000000",  # ::1
}


def _listening_addresses(port: int) -> set[str]:
    """Hex local addresses of the sockets listening on ``port`` (any process), from /proc/net/tcp{,6}."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            address, port_hex = fields[1].rsplit(":", 1)
            if fields[3] == "0A" and int(port_hex, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads Linux's /proc/net socket tables")
def test_an_embedded_ray_registers_and_listens_on_loopback_only():
    import ray  # before start_ray, as any caller's module may have done

    from orchestration.runtime import LOOPBACK, start_ray, stop_ray

    session = start_ray(None, 1)
    try:
        (node,) = ray.nodes()
        gcs_host, gcs_port = ray.get_runtime_context().gcs_address.rsplit(":", 1)
        assert node["NodeManagerAddress"] == LOOPBACK and gcs_host == LOOPBACK
        for port in (int(gcs_port), node["NodeManagerPort"], node["ObjectManagerPort"]):
            addresses = _listening_addresses(port)
            assert addresses and addresses <= LOOPBACK_HEX, (port, addresses)
    finally:
        stop_ray(session)
