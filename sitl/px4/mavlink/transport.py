"""The endpoint's transport: MAVLink URLs, the UDP socket and its peers, datagrams in and out.

Transport URLs: ``udpout://HOST:PORT`` sends to HOST:PORT from an ephemeral local port (PX4's
offboard link to a companion listening with ``udpin://``), ``udpin://HOST:PORT`` binds
HOST:PORT. Every peer that sent valid MAVLink within the last ``peer_timeout`` seconds also
receives everything we send.

Each message out is one datagram (the pymavlink codec writes through :class:`UdpLink`); a
datagram in may carry several messages, parsed with a fresh parser. Nothing here knows what a
message means.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from companion.params import ConfigError

_MAX_DATAGRAMS_PER_CYCLE = 256
_MAX_PEERS = 8


@dataclass(frozen=True)
class UdpEndpoint:
    """A parsed MAVLink URL: ``udpout`` sends to (host, port), ``udpin`` binds it."""

    mode: Literal["udpin", "udpout"]
    host: str
    port: int


def parse_mavlink_url(url: str) -> UdpEndpoint:
    """Parse ``udpout://HOST:PORT`` or ``udpin://HOST:PORT``; ValueError naming the URL."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in ("udpin", "udpout"):
        raise ValueError(
            f"MAVLink URL {url!r} must be udpout://HOST:PORT or udpin://HOST:PORT "
            "(udp:// is deprecated and ambiguous)"
        )
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or not port_text.isdigit():
        raise ValueError(f"MAVLink URL {url!r} must end in HOST:PORT")
    port = int(port_text)
    if not (0 < port < 65536 or (scheme == "udpin" and port == 0)):
        raise ValueError(f"MAVLink URL {url!r}: port must be 1..65535")
    return UdpEndpoint(mode="udpin" if scheme == "udpin" else "udpout", host=host, port=port)


@dataclass
class LinkCounters:
    """Traffic statistics of the endpoint (the vehicle thread counts into its own instance;
    :meth:`MavlinkVehicle.status` hands out copies)."""

    received: int = 0
    """Valid MAVLink messages received."""
    malformed: int = 0
    """Bad bytes / failed CRC / unknown message ids (pymavlink bad_data)."""
    ignored: int = 0
    """Valid messages addressed to another system or component."""
    commands: int = 0
    """Commands acknowledged (any result)."""
    sent: int = 0
    """Messages sent (per destination)."""
    send_errors: int = 0
    """sendto() failures (e.g. nobody listening on the remote port)."""
    handler_errors: int = 0
    """Messages whose handler raised unexpectedly (a bug; see VehicleStatus.last_handler_error)."""


class _Writer:
    """File-like sink for pymavlink: each write() is one datagram to every destination."""

    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link.send(bytes(data))


class UdpLink:
    """The endpoint's non-blocking UDP socket and the peers that receive what it sends.

    Every peer that sent valid MAVLink within the last ``peer_timeout`` seconds [wall] gets each
    datagram, and so does the remote of a ``udpout`` endpoint. Traffic is counted into
    ``counters`` (the endpoint's instance, shared with the message handlers).
    """

    def __init__(self, endpoint: UdpEndpoint, peer_timeout: float, counters: LinkCounters) -> None:
        self._endpoint = endpoint
        self._peer_timeout = peer_timeout
        self._counters = counters
        self._sock: socket.socket | None = None
        self._peers: dict[tuple[str, int], float] = {}
        self._remote: tuple[str, int] | None = None

    def codec(self, system_id: int, component_id: int) -> mavlink2.MAVLink:
        """A pymavlink MAVLink 2 codec sending as (``system_id``, ``component_id``) over this
        link: every ``*_send`` call goes out as one datagram."""
        mav = mavlink2.MAVLink(_Writer(self), system_id, component_id)
        mav.robust_parsing = True
        return mav

    # ---------------------------------------------------------------- lifecycle
    def open(self) -> None:
        """Bind (``udpin``), or resolve the remote and bind an ephemeral port (``udpout``).

        OSError if binding fails, ConfigError if the remote host does not resolve.
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if self._endpoint.mode == "udpin":
                sock.bind((self._endpoint.host, self._endpoint.port))
            else:
                try:  # resolve once: sendto() with a host name would resolve every time
                    remote_ip = socket.gethostbyname(self._endpoint.host)
                except OSError as exc:
                    raise ConfigError(f"cannot resolve {self._endpoint.host!r}: {exc}") from exc
                sock.bind(("127.0.0.1" if remote_ip.startswith("127.") else "0.0.0.0", 0))
                self._remote = (remote_ip, self._endpoint.port)
            sock.setblocking(False)
        except (OSError, ConfigError):
            sock.close()
            raise
        self._sock = sock

    def close(self) -> None:
        """Close the socket (nothing is sent afterwards); harmless when not open."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def is_open(self) -> bool:
        """Whether the socket is open."""
        return self._sock is not None

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) the socket is bound to."""
        assert self._sock is not None, "open() first"
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def wait(self, timeout: float) -> None:
        """Block until a datagram is waiting or ``timeout`` [s, wall] has passed."""
        assert self._sock is not None
        select.select([self._sock], [], [], timeout)

    # ------------------------------------------------------------------ traffic
    def live_peers(self, now: float) -> list[tuple[str, int]]:
        """The peers heard from within ``peer_timeout`` of ``now`` [s, monotonic]; forgets
        the others."""
        timeout = self._peer_timeout
        for addr in [a for a, seen in self._peers.items() if now - seen > timeout]:
            del self._peers[addr]
        return list(self._peers)

    def send(self, data: bytes) -> None:
        """Send one datagram to every live peer and the remote (nothing while closed)."""
        sock = self._sock
        if sock is None:
            return
        destinations = set(self.live_peers(time.monotonic()))
        if self._remote is not None:
            destinations.add(self._remote)
        for addr in destinations:
            try:
                sock.sendto(data, addr)
                self._counters.sent += 1
            except OSError:
                self._counters.send_errors += 1

    def receive(self, now: float) -> Iterator[Any]:
        """The valid messages waiting on the socket (at most 256 datagrams), in arrival order.

        Each message's sender is recorded as a peer (seen at ``now`` [s, monotonic]; at most 8
        peers) before the message is handed out. Bad bytes are counted as malformed and dropped.
        """
        assert self._sock is not None
        for _ in range(_MAX_DATAGRAMS_PER_CYCLE):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable surfaced on a UDP socket
                self._counters.send_errors += 1
                continue
            # A fresh parser per datagram: a truncated frame cannot corrupt the next one.
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            try:
                messages = parser.parse_buffer(data) or []
            except Exception:
                self._counters.malformed += 1
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self._counters.malformed += 1
                    continue
                self._counters.received += 1
                if addr not in self._peers and len(self._peers) >= _MAX_PEERS:
                    self.live_peers(now)  # expire old ones
                if addr in self._peers or len(self._peers) < _MAX_PEERS:
                    self._peers[(str(addr[0]), int(addr[1]))] = now
                yield msg


__all__ = ["LinkCounters", "UdpEndpoint", "UdpLink", "parse_mavlink_url"]
