"""Ring-detection input: an asyncio UDP listener for the version-1 detection datagrams.

Each datagram goes through, in this order (the cheapest checks first, so that a flood of
garbage costs as little as possible):

1. a token-bucket rate limit (``max_rate`` datagrams/s, bursts of ``burst``) on the loop's
   monotonic clock — excess datagrams are dropped unread and counted ``rate_limited``;
2. :func:`companion.estimation.detection_format.decode` — size, UTF-8, JSON, schema version, fields,
   types, finite numbers, ranges, unit normal, covariance; counted by its
   :class:`~companion.estimation.detection_format.RejectReason` value;
3. timestamp plausibility against the receiver's clock (injectable, default ``time.time``,
   the clock the sender stamps with): more than ``max_future`` ahead is ``stamp_in_future``,
   more than ``max_age`` behind is ``stamp_too_old``;
4. the valid detection is handed to the ``on_detection(detection, received_at)`` callback
   (``received_at`` on the same clock) and counted ``accepted``; if the callback raises, the
   datagram is counted ``handler_error`` instead. Every datagram gets exactly one count.

Nothing a sender can put in a datagram raises out of the listener: anything unexpected is
counted ``internal_error``. Every reason is logged once (WARNING) and then only counted, so
a flood cannot flood the log either. The listener binds 127.0.0.1 by default.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from companion.estimation.detection_format import (
    DetectionFormatError,
    RejectReason,
    RingDetection,
    decode,
)
from companion.estimation.ring_estimator import RingEstimator
from companion.params import ConfigError, require_positive, section_from_mapping

log = logging.getLogger(__name__)

ACCEPTED = "accepted"
STAMP_IN_FUTURE = "stamp_in_future"
STAMP_TOO_OLD = "stamp_too_old"
RATE_LIMITED = "rate_limited"
HANDLER_ERROR = "handler_error"
INTERNAL_ERROR = "internal_error"
SOCKET_ERROR = "socket_error"

COUNTER_NAMES: tuple[str, ...] = (
    ACCEPTED,
    *(r.value for r in RejectReason),
    STAMP_IN_FUTURE,
    STAMP_TOO_OLD,
    RATE_LIMITED,
    HANDLER_ERROR,
    INTERNAL_ERROR,
    SOCKET_ERROR,
)
"""Every counter the listener keeps: ``accepted`` and one per rejection reason."""

DetectionCallback = Callable[[RingDetection, float], Any]
"""``on_detection(detection, received_at)``; ``received_at`` [s] on the listener's clock."""


@dataclass(frozen=True)
class DetectionInputParams:
    """Where and how strictly to listen for detections (TOML table ``[detections]``)."""

    host: str = "127.0.0.1"
    """Local IP address to bind (an IPv4 or IPv6 literal); 127.0.0.1 keeps it on the host."""
    port: int = 5005
    """Local UDP port; 0 lets the OS choose a free one."""
    max_future: float = 0.05
    """Accept stamps up to this far [s] ahead of the receiver's clock (clock skew)."""
    max_age: float = 1.0
    """Reject stamps older than this [s] against the receiver's clock."""
    max_rate: float = 1000.0
    """Datagrams per second admitted for parsing; the excess is dropped unread."""
    burst: int = 100
    """Datagrams admitted back to back before the rate limit applies."""

    def __post_init__(self) -> None:
        try:
            ipaddress.ip_address(self.host)
        except ValueError:
            raise ConfigError(
                f"detections.host must be an IP address literal, got {self.host!r}"
            ) from None
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise ConfigError(f"detections.port must be an integer, got {self.port!r}")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"detections.port must be in [0, 65535], got {self.port!r}")
        require_positive("detections.max_future", self.max_future)
        require_positive("detections.max_age", self.max_age)
        require_positive("detections.max_rate", self.max_rate)
        if isinstance(self.burst, bool) or not isinstance(self.burst, int) or self.burst < 1:
            raise ConfigError(f"detections.burst must be an integer >= 1, got {self.burst!r}")

    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str, Any], where: str = "detections"
    ) -> DetectionInputParams:
        """Build from a TOML table; unknown keys, wrong types and bad values raise ConfigError."""
        return section_from_mapping(cls, mapping, where)


def estimator_sink(estimator: RingEstimator) -> DetectionCallback:
    """A callback that fuses each detection into ``estimator`` with its receive time."""

    def sink(detection: RingDetection, received_at: float) -> None:
        estimator.add(detection, now=received_at)

    return sink


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, listener: DetectionListener) -> None:
        self._listener = listener

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._listener._receive(data)

    def error_received(self, exc: Exception) -> None:
        self._listener._count(SOCKET_ERROR, str(exc))

    def connection_lost(self, exc: Exception | None) -> None:
        self._listener._closed.set()


class DetectionListener:
    """Listen for detection datagrams and hand the valid ones to ``on_detection``.

    Use as ``async with DetectionListener(params, callback) as listener: ...`` or call
    :meth:`start` and :meth:`close`. ``clock`` [s] is the clock detections are stamped with.
    """

    def __init__(
        self,
        params: DetectionInputParams | None = None,
        on_detection: DetectionCallback | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.params = params if params is not None else DetectionInputParams()
        self._on_detection = on_detection
        self._clock = clock
        self._counts: Counter[str] = Counter()
        self._logged: set[str] = set()
        self._transport: asyncio.DatagramTransport | None = None
        self._closed = asyncio.Event()
        self._tokens = float(self.params.burst)
        self._refilled_at = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self.last_detection: RingDetection | None = None
        """The newest valid detection received (by arrival), or None."""

    # ---- lifecycle ----
    async def start(self) -> tuple[str, int]:
        """Bind the socket; returns the bound (host, port)."""
        if self._transport is not None:
            raise RuntimeError("DetectionListener already started")
        self._loop = asyncio.get_running_loop()
        self._refilled_at = self._loop.time()
        family = socket.AF_INET6 if ":" in self.params.host else socket.AF_INET
        transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(self.params.host, self.params.port), family=family
        )
        self._transport = transport
        return self.address

    async def close(self) -> None:
        """Close the socket and wait until it is released (idempotent)."""
        if self._transport is None:
            return
        self._transport.close()
        await self._closed.wait()

    async def __aenter__(self) -> DetectionListener:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        if self._transport is None:
            raise RuntimeError("DetectionListener not started")
        name = self._transport.get_extra_info("sockname")
        return str(name[0]), int(name[1])

    @property
    def counts(self) -> dict[str, int]:
        """Datagrams by outcome: ``accepted`` and every rejection reason (all keys present)."""
        return {name: self._counts[name] for name in COUNTER_NAMES}

    @property
    def received(self) -> int:
        """Datagrams received in total (accepted or not; socket errors excluded)."""
        return sum(v for k, v in self._counts.items() if k != SOCKET_ERROR)

    # ---- per datagram ----
    def _count(self, reason: str, detail: str = "") -> None:
        self._counts[reason] += 1
        if reason not in self._logged and reason != ACCEPTED:
            self._logged.add(reason)
            log.warning(
                "detection datagram rejected (%s) %s; further ones only counted", reason, detail
            )

    def _admit(self) -> bool:
        assert self._loop is not None
        now = self._loop.time()
        rate, burst = self.params.max_rate, float(self.params.burst)
        self._tokens = min(burst, self._tokens + (now - self._refilled_at) * rate)
        self._refilled_at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def _receive(self, data: bytes) -> None:
        try:
            self._handle(data)
        except Exception as exc:  # never let a datagram take the listener down
            self._count(INTERNAL_ERROR, repr(exc)[:120])

    def _handle(self, data: bytes) -> None:
        if not self._admit():
            self._count(RATE_LIMITED)
            return
        now = self._clock()
        try:
            detection = decode(data)
        except DetectionFormatError as exc:
            self._count(exc.reason.value, str(exc)[:120])
            return
        if detection.stamp > now + self.params.max_future:
            self._count(STAMP_IN_FUTURE, f"{detection.stamp - now:.3f} s ahead")
            return
        if detection.stamp < now - self.params.max_age:
            self._count(STAMP_TOO_OLD, f"{now - detection.stamp:.3f} s old")
            return
        self.last_detection = detection
        if self._on_detection is not None:
            try:
                self._on_detection(detection, now)
            except Exception as exc:
                self._count(HANDLER_ERROR, repr(exc)[:120])
                return
        self._count(ACCEPTED)
