"""MAVLink URLs of the stand-in's endpoint."""

from __future__ import annotations

import pytest

from sitl.px4.mavlink.transport import parse_mavlink_url


def test_mavlink_url_parsing():
    assert parse_mavlink_url("udpout://127.0.0.1:14540").mode == "udpout"
    assert parse_mavlink_url("udpin://0.0.0.0:14550").port == 14550
    for bad in ("udp://:14540", "tcp://1.2.3.4:5", "udpout://127.0.0.1", "udpout://h:99999"):
        with pytest.raises(ValueError, match="MAVLink URL"):
            parse_mavlink_url(bad)
