"""Ring-detection input: UDP detection datagrams received in a thread of their own.

The socket is served by a receiver thread, not by the asyncio loop, so that a flood of
datagrams costs the control loop nothing but the GIL the thread briefly holds: the thread
drains the socket in bursts (one ``select`` per burst), and only valid detections cross to
the loop (``call_soon_threadsafe``), where they are fused. Each datagram goes through, in
this order, cheapest first:

1. the sender: with ``source`` set (the camera's fixed HOST:PORT) the socket is
   ``connect()``-ed to it and the kernel drops every other datagram before we see it;
   otherwise a sender outside ``allowed_senders`` (networks; default: loopback only) is
   dropped unread and counted ``sender_not_allowed``;
2. a token bucket *per sender* (``max_rate`` datagrams/s, bursts of ``burst``): excess
   datagrams are dropped unread and counted ``rate_limited``, so one noisy sender cannot
   starve the camera. At most ``max_senders`` buckets are kept; a new sender replaces the one
   with the fewest accepted detections (a flood from rotating ports cannot evict the camera);
3. :func:`companion.estimation.detection_format.decode` — size, UTF-8, JSON,
   schema version, fields, types, finite numbers, ranges, unit normal, covariance; counted by
   its :class:`~companion.estimation.detection_format.RejectReason` value;
4. timestamp plausibility against the receiver's clock (injectable, default ``time.time``,
   the clock the sender stamps with): more than ``max_future`` ahead is ``stamp_in_future``,
   more than ``max_age`` behind is ``stamp_too_old``;
5. on the loop, the valid detection is handed to ``on_detection(detection, received_at)``
   (``received_at`` on the same clock) and counted ``accepted``; a camera-frame detection the
   callback cannot place in the world (its stamp outside PX4's pose history:
   :class:`~companion.estimation.camera_frame.PlacementError`) is counted by that reason
   (``before_pose_history``, ``after_pose_history``, ``pose_gap``, ``no_pose``); if the
   callback raises anything else, it is counted ``handler_error``. Every datagram that
   reaches us gets exactly one count.

Nothing a sender can put in a datagram raises out of the listener: anything unexpected is
counted ``internal_error``. Every reason is logged once (WARNING) and then only counted, so
a flood cannot flood the log either. The listener binds 127.0.0.1 by default.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from companion.estimation.camera_frame import PLACEMENT_REASONS, CameraPlacement, PlacementError
from companion.estimation.detection_format import (
    FRAME_CAMERA,
    MAX_DATAGRAM_BYTES,
    DetectionFormatError,
    RejectReason,
    RingDetection,
    decode,
)
from companion.estimation.ring_estimator import RingEstimator
from companion.params import ConfigError, require_positive, section_from_mapping

log = logging.getLogger(__name__)

ACCEPTED = "accepted"
SENDER_NOT_ALLOWED = "sender_not_allowed"
STAMP_IN_FUTURE = "stamp_in_future"
STAMP_TOO_OLD = "stamp_too_old"
RATE_LIMITED = "rate_limited"
HANDLER_ERROR = "handler_error"
INTERNAL_ERROR = "internal_error"
SOCKET_ERROR = "socket_error"

COUNTER_NAMES: tuple[str, ...] = (
    ACCEPTED,
    *(r.value for r in RejectReason),
    *PLACEMENT_REASONS,
    SENDER_NOT_ALLOWED,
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


def _host_port(text: str, where: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(f"{where} must be IP:PORT with an IP literal, got {text!r}") from None
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"{where} must be IP:PORT with a port in [1, 65535], got {text!r}")
    return host, int(port)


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
    max_rate: float = 200.0
    """Datagrams per second admitted for parsing *per sender*; the excess is dropped unread."""
    burst: int = 50
    """Datagrams of one sender admitted back to back before its rate limit applies."""
    allowed_senders: tuple[str, ...] = ("127.0.0.0/8", "::1/128")
    """Networks (CIDR or single addresses) datagrams may come from; others are dropped unread."""
    source: str = ""
    """``IP:PORT`` of the one sender to accept (the camera bound to a fixed port): the socket
    is connected to it, so the kernel drops everything else. Empty: any allowed sender."""
    max_senders: int = 8
    """Senders tracked with a rate-limit bucket each."""
    receive_buffer: int = 1 << 20
    """Requested socket receive buffer [bytes] (the kernel caps it at net.core.rmem_max)."""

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
        for name in ("burst", "max_senders", "receive_buffer"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"detections.{name} must be an integer >= 1, got {value!r}")
        networks = self.networks  # validates
        if not networks:
            raise ConfigError("detections.allowed_senders must name at least one network")
        if self.source:
            host, _ = _host_port(self.source, "detections.source")
            address = ipaddress.ip_address(host)
            if not any(address in n for n in networks):
                raise ConfigError(
                    f"detections.source {self.source!r} is outside detections.allowed_senders"
                )
            if address.version != ipaddress.ip_address(self.host).version:
                raise ConfigError("detections.source and detections.host differ in IP version")

    @property
    def networks(self) -> tuple[ipaddress.IPv4Network | ipaddress.IPv6Network, ...]:
        """``allowed_senders`` parsed."""
        out = []
        for text in self.allowed_senders:
            try:
                out.append(ipaddress.ip_network(text, strict=False))
            except ValueError:
                raise ConfigError(
                    f"detections.allowed_senders: {text!r} is not a network or address"
                ) from None
        return tuple(out)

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


class PlacingSink:
    """The service's detection callback: camera-frame detections placed in the world first,
    waiting for PX4's odometry of their capture instant when it has not arrived yet.

    A detection stamped after the newest odometry is held (at most ``max_wait`` seconds of
    ``clock``) and placed by interpolation once :meth:`poses_arrived` (the link calls it for
    every odometry) finds the stamp covered; if no odometry covers it in time, it is placed
    with the newest pose brought forward (``camera.max_extrapolation``) or refused. A refusal
    of a held detection, which the listener already counted ``accepted``, goes to
    ``refused(reason, detail)`` (:meth:`DetectionListener.reclassify`); every other
    :class:`~companion.estimation.camera_frame.PlacementError` to the listener at once.
    """

    def __init__(
        self,
        placement: CameraPlacement,
        sink: DetectionCallback,
        clock: Callable[[], float],
        max_wait: float,
    ) -> None:
        self._placement = placement
        self._sink = sink
        self._clock = clock
        self._max_wait = max_wait
        self._held: list[tuple[RingDetection, float]] = []
        self.refused: Callable[[str, str], None] | None = None
        self.waited = 0
        """Detections held for their odometry (placed or refused later)."""

    def _uncovered(self, detection: RingDetection) -> bool:
        """Whether the detection's stamp is newer than the newest odometry (PX4's clock known)."""
        if detection.frame != FRAME_CAMERA:
            return False
        span = self._placement.history.span
        offset = self._placement.clock.offset
        return span is not None and offset is not None and detection.stamp - offset > span[1]

    def __call__(self, detection: RingDetection, received_at: float) -> Any:
        if self._uncovered(detection):
            self._held.append((detection, received_at))
            self.waited += 1
            return None
        return self._sink(self._placement(detection), received_at)

    def poses_arrived(self) -> None:
        """Place the held detections the odometry now covers, or whose wait is over."""
        if not self._held:
            return
        now = self._clock()
        keep = []
        for detection, received_at in self._held:
            if self._uncovered(detection) and now - received_at < self._max_wait:
                keep.append((detection, received_at))
                continue
            try:
                self._sink(self._placement(detection), received_at)
            except PlacementError as exc:
                if self.refused is not None:
                    self.refused(exc.reason, str(exc)[:120])
            except Exception as exc:
                if self.refused is not None:
                    self.refused(HANDLER_ERROR, repr(exc)[:120])
        self._held = keep


class _Bucket:
    __slots__ = ("accepted", "refilled_at", "tokens")

    def __init__(self, tokens: float, now: float) -> None:
        self.tokens = tokens
        self.refilled_at = now
        self.accepted = 0


_BURST_READS = 256
"""Datagrams read per wake-up before the stop flag is looked at again."""


class DetectionListener:
    """Listen for detection datagrams and hand the valid ones to ``on_detection``.

    Use as ``async with DetectionListener(params, callback) as listener: ...`` or call
    :meth:`start` and :meth:`close` (from the loop that should run ``on_detection``).
    ``clock`` [s] is the clock detections are stamped with.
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
        self._networks = self.params.networks
        self._counts: Counter[str] = Counter()
        self._counts_lock = threading.Lock()
        self._logged: set[str] = set()
        self._sock: socket.socket | None = None
        self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._buckets: dict[Any, _Bucket] = {}
        self._max_rate = float(self.params.max_rate)
        self._burst = float(self.params.burst)
        self._allowed_cache: dict[str, bool] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self.last_detection: RingDetection | None = None
        """The newest valid detection received (by arrival), or None."""
        self.cpu_seconds = 0.0
        """CPU time the receiver thread used [s] (known once closed): the input's cost."""
        self.seq_span: tuple[int, int] | None = None
        """(lowest, highest) sender sequence number accepted: with one camera,
        ``highest - lowest + 1 - accepted`` detections were lost on the way or rejected."""

    # ---- lifecycle ----
    async def start(self) -> tuple[str, int]:
        """Bind the socket and start the receiver thread; returns the bound (host, port)."""
        if self._sock is not None:
            raise RuntimeError("DetectionListener already started")
        self._loop = asyncio.get_running_loop()
        family = socket.AF_INET6 if ":" in self.params.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.params.receive_buffer)
            sock.bind((self.params.host, self.params.port))
            if self.params.source:
                sock.connect(_host_port(self.params.source, "detections.source"))
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._wake_r, self._wake_w = os.pipe2(os.O_CLOEXEC | os.O_NONBLOCK)
        self._thread = threading.Thread(target=self._run, name="detections", daemon=True)
        self._thread.start()
        return self.address

    async def close(self) -> None:
        """Stop the receiver thread and close the socket (idempotent)."""
        if self._sock is None:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._thread.join)
            self._thread = None
        self._sock.close()
        os.close(self._wake_r)
        os.close(self._wake_w)
        self._sock = None

    async def __aenter__(self) -> DetectionListener:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        if self._sock is None:
            raise RuntimeError("DetectionListener not started")
        name = self._sock.getsockname()
        return str(name[0]), int(name[1])

    @property
    def counts(self) -> dict[str, int]:
        """Datagrams by outcome: ``accepted`` and every rejection reason (all keys present)."""
        with self._counts_lock:
            return {name: self._counts[name] for name in COUNTER_NAMES}

    @property
    def received(self) -> int:
        """Datagrams counted in total (accepted or not; socket errors excluded)."""
        with self._counts_lock:
            return sum(v for k, v in self._counts.items() if k != SOCKET_ERROR)

    def reclassify(self, reason: str, detail: str = "") -> None:
        """A detection counted ``accepted`` turned out ``reason`` (a held camera-frame detection
        refused later): the count moves, every datagram keeps exactly one."""
        with self._counts_lock:
            self._counts[ACCEPTED] -= 1
        self._count(reason, detail)

    # ---- counting (any thread) ----
    def _count(self, reason: str, detail: str = "", n: int = 1) -> None:
        with self._counts_lock:
            self._counts[reason] += n
            first = reason not in self._logged and reason != ACCEPTED
            if first:
                self._logged.add(reason)
        if first:
            log.warning(
                "detection datagram rejected (%s) %s; further ones only counted", reason, detail
            )

    # ---- the receiver thread ----
    def _run(self) -> None:
        sock = self._sock
        assert sock is not None
        fd = sock.fileno()
        try:
            self._serve(sock, fd)
        finally:
            self.cpu_seconds = time.thread_time()

    def _serve(self, sock: socket.socket, fd: int) -> None:
        recvfrom = sock.recvfrom
        handle = self._handle
        size = MAX_DATAGRAM_BYTES + 1
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([fd, self._wake_r], [], [])
            except OSError as exc:  # pragma: no cover - the socket went away under us
                self._count(SOCKET_ERROR, str(exc))
                return
            if fd not in readable:
                continue
            # a flood is mostly dropped by the token bucket: those drops are counted once per
            # burst (one lock instead of one per datagram), the rest one by one
            dropped = 0
            for _ in range(_BURST_READS):
                try:
                    data, addr = recvfrom(size)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:  # e.g. ICMP errors reported on a connected socket
                    self._count(SOCKET_ERROR, str(exc))
                    break
                try:
                    if not handle(data, addr):
                        dropped += 1
                except Exception as exc:  # never let a datagram take the listener down
                    self._count(INTERNAL_ERROR, repr(exc)[:120])
            if dropped:
                self._count(RATE_LIMITED, n=dropped)

    def _allowed(self, host: str) -> bool:
        allowed = self._allowed_cache.get(host)
        if allowed is None:
            address = ipaddress.ip_address(host.split("%")[0])
            allowed = any(address in network for network in self._networks)
            if len(self._allowed_cache) > 1024:
                self._allowed_cache.clear()
            self._allowed_cache[host] = allowed
        return allowed

    def _bucket(self, sender: Any, now: float) -> _Bucket:
        bucket = self._buckets.get(sender)
        if bucket is None:
            if len(self._buckets) >= self.params.max_senders:
                # replace the sender with the fewest accepted detections (the least recently
                # refilled among equals): flood sockets never displace the camera
                victim = min(
                    self._buckets,
                    key=lambda k: (self._buckets[k].accepted, self._buckets[k].refilled_at),
                )
                del self._buckets[victim]
            bucket = self._buckets[sender] = _Bucket(float(self.params.burst), now)
        return bucket

    def _handle(self, data: bytes, addr: Any) -> bool:
        """Count the datagram's outcome, or return False if the sender's bucket is empty
        (the caller counts those ``rate_limited`` in bulk)."""
        if not self._allowed(addr[0]):
            self._count(SENDER_NOT_ALLOWED, str(addr[0]))
            return True
        now_mono = time.monotonic()
        bucket = self._buckets.get(addr) or self._bucket(addr, now_mono)
        tokens = bucket.tokens + (now_mono - bucket.refilled_at) * self._max_rate
        bucket.refilled_at = now_mono
        if tokens < 1.0:
            bucket.tokens = tokens
            return False
        bucket.tokens = min(self._burst, tokens) - 1.0
        now = self._clock()
        try:
            detection = decode(data)
        except DetectionFormatError as exc:
            self._count(exc.reason.value, str(exc)[:120])
            return True
        if detection.stamp > now + self.params.max_future:
            self._count(STAMP_IN_FUTURE, f"{detection.stamp - now:.3f} s ahead")
            return True
        if detection.stamp < now - self.params.max_age:
            self._count(STAMP_TOO_OLD, f"{now - detection.stamp:.3f} s old")
            return True
        bucket.accepted += 1
        assert self._loop is not None
        try:
            self._loop.call_soon_threadsafe(self._deliver, detection, now)
        except RuntimeError:  # the loop is closed: we are shutting down
            self._count(INTERNAL_ERROR, "event loop closed")
        return True

    # ---- on the loop ----
    def _deliver(self, detection: RingDetection, received_at: float) -> None:
        self.last_detection = detection
        span = self.seq_span
        seq = detection.seq
        self.seq_span = (seq, seq) if span is None else (min(span[0], seq), max(span[1], seq))
        if self._on_detection is not None:
            try:
                self._on_detection(detection, received_at)
            except PlacementError as exc:
                self._count(exc.reason, str(exc)[:120])
                return
            except Exception as exc:
                self._count(HANDLER_ERROR, repr(exc)[:120])
                return
        self._count(ACCEPTED)
