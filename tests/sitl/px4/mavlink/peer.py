"""Test helper: a raw pymavlink peer on its own loopback socket."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2


class RawClient:
    """A pymavlink peer on its own socket (sysid 245 / compid 190 like a ground station)."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        self.mav.robust_parsing = True

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    def drain(self) -> int:
        """Discard everything received so far (a full buffer would drop new replies)."""
        n = 0
        self.sock.settimeout(0.0)
        try:
            while True:
                self.sock.recv(65535)
                n += 1
        except (BlockingIOError, TimeoutError):
            return n
        finally:
            self.sock.settimeout(0.05)

    def receive(self, predicate: Callable[[Any], bool], timeout: float = 2.0) -> Any | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA" and predicate(msg):
                    return msg
        return None

    def command(self, command: int, *params: float, target=(1, 1), timeout=2.0) -> Any | None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(self.mav.command_long_encode(target[0], target[1], command, 0, *p))
        return self.receive(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, timeout
        )
