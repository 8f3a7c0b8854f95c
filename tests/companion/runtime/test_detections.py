"""Detection listener over a real UDP socket on 127.0.0.1 (free ports, pytest-asyncio).

Every datagram must be counted exactly once, by reason, and nothing a sender does may raise
out of the listener (the loop's exception handler is watched).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
from collections import Counter
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.estimation.detection_format import (
    MAX_DATAGRAM_BYTES,
    DetectionFormatError,
    RejectReason,
    RingDetection,
    decode,
    encode,
)
from companion.estimation.ring_estimator import RingEstimator, TrackState
from companion.params import ConfigError
from companion.runtime.detections import (
    COUNTER_NAMES,
    DetectionInputParams,
    DetectionListener,
    estimator_sink,
)

NOW = 1_765_522_543.0
"""The receiver's (fake) clock: detections are stamped relative to it."""

FUZZ_PARAMS = DetectionInputParams(port=0, max_rate=1e6, burst=100_000)


def clock() -> float:
    return NOW


def valid_obj(stamp: float = NOW - 0.05, seq: int = 0) -> dict[str, Any]:
    return {
        "v": 1,
        "stamp": stamp,
        "seq": seq,
        "frame": "ned",
        "position": [1.0, 2.0, 0.7],
        "normal": [0.0, 1.0, 0.0],
    }


def dumps(obj: Any) -> bytes:
    return json.dumps(obj).encode("utf-8")  # NaN / Infinity become JSON literals


def expected_reason(data: bytes, params: DetectionInputParams = FUZZ_PARAMS) -> str:
    """Oracle for one datagram: the decode reason, else the stamp check, else accepted."""
    try:
        d = decode(data)
    except DetectionFormatError as exc:
        return exc.reason.value
    if d.stamp > NOW + params.max_future:
        return "stamp_in_future"
    if d.stamp < NOW - params.max_age:
        return "stamp_too_old"
    return "accepted"


@contextlib.asynccontextmanager
async def listening(
    params: DetectionInputParams = FUZZ_PARAMS, callback: Any = None
) -> AsyncIterator[tuple[DetectionListener, socket.socket, list[dict[str, Any]]]]:
    """A started listener, a UDP sender socket and the loop's recorded exception contexts."""
    loop = asyncio.get_running_loop()
    errors: list[dict[str, Any]] = []
    old_handler = loop.get_exception_handler()
    loop.set_exception_handler(lambda _loop, ctx: errors.append(ctx))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        async with DetectionListener(params, callback, clock=clock) as listener:
            yield listener, sender, errors
    finally:
        sender.close()
        loop.set_exception_handler(old_handler)


async def wait_received(listener: DetectionListener, n: int, timeout: float = 5.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while listener.received < n:
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"only {listener.received} of {n} datagrams arrived")
        await asyncio.sleep(0.002)


# ---------------------------------------------------------------------------- parameters


def test_params_defaults_and_validation() -> None:
    p = DetectionInputParams()
    assert p.host == "127.0.0.1" and 0 < p.port < 65536
    assert DetectionInputParams.from_mapping({"host": "::1", "port": 0}).host == "::1"
    cases: list[tuple[dict[str, Any], str]] = [
        ({"host": "localhost"}, "detections.host"),
        ({"host": "1.2.3"}, "detections.host"),
        ({"port": 70000}, "detections.port"),
        ({"port": True}, "detections.port"),
        ({"max_age": 0.0}, "detections.max_age"),
        ({"max_rate": -1.0}, "detections.max_rate"),
        ({"burst": 0}, "detections.burst"),
        ({"prot": 1}, "detections.prot"),
    ]
    for table, key in cases:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            DetectionInputParams.from_mapping(table)


# ---------------------------------------------------------------------------- behaviour


@pytest.mark.asyncio
async def test_valid_detections_reach_the_estimator() -> None:
    est = RingEstimator()
    async with listening(callback=estimator_sink(est)) as (listener, sender, errors):
        host, port = listener.address
        assert host == "127.0.0.1" and port != 0
        rng = np.random.default_rng(0)
        for i in range(10):
            d = RingDetection(
                stamp=NOW - 0.45 + 0.045 * i,
                position=np.array([1.0, 2.0, 0.7]) + rng.normal(0, 0.02, 3),
                normal=np.array([0.0, 1.0, 0.0]),
                covariance=4e-4 * np.eye(3),
                seq=i,
            )
            sender.sendto(encode(d), (host, port))
        await wait_received(listener, 10)
        assert listener.counts["accepted"] == 10
        assert est.state(NOW) is TrackState.CONFIRMED
        np.testing.assert_allclose(est.predict(NOW).positions[0], [1.0, 2.0, 0.7], atol=0.03)
        assert listener.last_detection is not None and listener.last_detection.seq == 9
        assert not errors


def _reason_table() -> list[tuple[bytes, str]]:
    def obj(**changes: Any) -> bytes:
        o = valid_obj()
        o.update(changes)
        return dumps(o)

    missing = valid_obj()
    del missing["normal"]
    return [
        (dumps(valid_obj()), "accepted"),
        (b"\xff\xfe\x00garbage", RejectReason.NOT_UTF8.value),
        (b"{not json", RejectReason.NOT_JSON.value),
        (b"[1, 2, 3]", RejectReason.NOT_OBJECT.value),
        (obj(v=3), RejectReason.WRONG_VERSION.value),
        (obj(v="1"), RejectReason.WRONG_VERSION.value),
        (dumps(missing), RejectReason.MISSING_FIELD.value),
        (obj(colour="red"), RejectReason.UNKNOWN_FIELD.value),
        (obj(position=[1.0, 2.0]), RejectReason.BAD_TYPE.value),
        (obj(position=[float("nan"), 2.0, 0.7]), RejectReason.NOT_FINITE.value),
        (obj(stamp=float("inf")), RejectReason.NOT_FINITE.value),
        (obj(position=[1e6, 2.0, 0.7]), RejectReason.OUT_OF_RANGE.value),
        (obj(stamp=10**400), RejectReason.OUT_OF_RANGE.value),
        (obj(normal=[0.0, 2.0, 0.0]), RejectReason.NOT_UNIT_NORMAL.value),
        (obj(covariance=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), RejectReason.BAD_COVARIANCE.value),
        (obj(frame="enu"), RejectReason.BAD_FRAME.value),
        (obj(frame="camera"), RejectReason.BAD_FRAME.value),  # version 1 is world NED only
        (obj(v=2, frame="enu"), RejectReason.BAD_FRAME.value),
        (dumps({k: v for k, v in valid_obj().items() if k != "frame"} | {"v": 2}), "missing_field"),
        (obj(v=2, frame="camera", position=[-0.1, 0.0, 1.0]), RejectReason.OUT_OF_RANGE.value),
        (obj(v=2, frame="camera", normal=[0.0, 0.5, 0.0]), RejectReason.NOT_UNIT_NORMAL.value),
        (obj(v=2, frame="camera", position=[1.0, math.nan, 0.0]), "not_finite"),
        (obj(v=2, frame="camera", covariance=[[1, 0, 0], [0, -1, 0], [0, 0, 1]]), "bad_covariance"),
        (b" " * (MAX_DATAGRAM_BYTES + 1), RejectReason.TOO_LARGE.value),
        (obj(stamp=NOW + 1.0), "stamp_in_future"),
        (obj(stamp=NOW - 10.0), "stamp_too_old"),
    ]


@pytest.mark.asyncio
async def test_every_rejection_reason_is_counted() -> None:
    table = _reason_table()
    async with listening() as (listener, sender, errors):
        for data, _ in table:
            sender.sendto(data, listener.address)
        await wait_received(listener, len(table))
        counts = listener.counts
        assert set(counts) == set(COUNTER_NAMES)
        assert counts == {**dict.fromkeys(COUNTER_NAMES, 0), **Counter(r for _, r in table)}
        assert not errors
    # the oracle used by the fuzz test agrees with the hand-made table
    assert [expected_reason(d) for d, _ in table] == [r for _, r in table]


@pytest.mark.asyncio
async def test_a_failing_callback_is_counted_and_does_not_stop_the_listener() -> None:
    seen: list[float] = []

    def callback(d: RingDetection, received_at: float) -> None:
        seen.append(received_at)
        if d.seq == 1:
            raise RuntimeError("downstream bug")

    async with listening(callback=callback) as (listener, sender, errors):
        for seq in range(3):
            sender.sendto(dumps(valid_obj(seq=seq)), listener.address)
        await wait_received(listener, 3)
        assert listener.counts["accepted"] == 2 and listener.counts["handler_error"] == 1
        assert seen == [NOW, NOW, NOW]
        assert not errors


@pytest.mark.asyncio
async def test_a_detection_the_callback_cannot_place_is_counted_by_its_reason() -> None:
    from companion.estimation.camera_frame import (
        BEFORE_POSE_HISTORY,
        CameraMountParams,
        CameraPlacement,
        ClockOffset,
        PoseHistory,
    )
    from companion.runtime.detections import PlacingSink

    history, offset = PoseHistory(), ClockOffset()
    offset.add(NOW, 50.0)  # PX4 time 50 s is NOW on the wall clock
    history.add(50.0, np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3), np.zeros(3))
    history.add(50.02, np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3), np.zeros(3))
    placed: list[RingDetection] = []
    sink = PlacingSink(
        CameraPlacement(CameraMountParams(), history, offset),
        lambda d, _: placed.append(d),
        clock=clock,
        max_wait=0.1,
    )
    camera = valid_obj(stamp=NOW + 0.01) | {"v": 2, "frame": "camera", "position": [1.0, 0, 0]}
    early = camera | {"stamp": NOW - 0.2, "seq": 1}
    async with listening(callback=sink) as (listener, sender, errors):
        for obj in (camera, early, valid_obj(seq=2)):
            sender.sendto(dumps(obj), listener.address)
        await wait_received(listener, 3)
    assert listener.counts["accepted"] == 2 and listener.counts[BEFORE_POSE_HISTORY] == 1
    assert [d.frame for d in placed] == ["ned", "ned"]
    np.testing.assert_allclose(placed[0].position, [1.2, 0.0, 0.0])  # nose camera, 1 m ahead
    assert not errors


@pytest.mark.asyncio
async def test_a_detection_ahead_of_the_odometry_waits_for_it_and_is_interpolated() -> None:
    from companion.estimation.camera_frame import (
        AFTER_POSE_HISTORY,
        CameraMountParams,
        CameraPlacement,
        ClockOffset,
        PoseHistory,
    )
    from companion.runtime.detections import PlacingSink

    history, offset = PoseHistory(), ClockOffset()
    offset.add(NOW - 0.04, 50.0)  # PX4 time 50 s is NOW - 0.04 s on the wall clock
    east = np.array([0.0, 1.0, 0.0])
    for k in range(3):  # the vehicle at 1 m/s east, odometry up to NOW - 0.0
        history.add(50.0 + 0.02 * k, 0.02 * k * east, [1.0, 0, 0, 0], east, np.zeros(3))
    placed: list[tuple[RingDetection, float]] = []
    clock_now = {"t": NOW}
    sink = PlacingSink(
        CameraPlacement(CameraMountParams(max_extrapolation=0.0), history, offset),
        lambda d, r: placed.append((d, r)),
        clock=lambda: clock_now["t"],
        max_wait=0.1,
    )
    refused: list[str] = []
    sink.refused = lambda reason, detail: refused.append(reason)
    ahead = RingDetection(NOW + 0.01, np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), frame="camera")
    sink(ahead, NOW + 0.05)  # captured 10 ms after the newest odometry: it waits
    assert not placed and sink.waited == 1
    history.add(50.06, 0.06 * east, [1.0, 0, 0, 0], east, np.zeros(3))
    sink.poses_arrived()  # now covered: interpolated at 50.05 s
    assert len(placed) == 1 and placed[0][1] == NOW + 0.05
    np.testing.assert_allclose(placed[0][0].position, [1.2, 0.05, 0.0], atol=1e-6)
    late = RingDetection(NOW + 0.2, np.array([1.0, 0, 0]), np.array([1.0, 0, 0]), frame="camera")
    sink(late, NOW + 0.25)
    clock_now["t"] = NOW + 0.4  # no odometry came for it in time: refused
    sink.poses_arrived()
    assert refused == [AFTER_POSE_HISTORY] and len(placed) == 1


@pytest.mark.asyncio
async def test_flood_is_rate_limited_and_the_listener_keeps_working() -> None:
    params = DetectionInputParams(port=0, max_rate=500.0, burst=50)
    async with listening(params) as (listener, sender, errors):
        sent = 0
        for _ in range(40):
            for _ in range(100):
                sender.sendto(b"\x00" * 64, listener.address)
                sent += 1
            await asyncio.sleep(0)
        # wait until the kernel queue is drained (some of the flood may have been dropped)
        previous = -1
        while listener.received != previous:
            previous = listener.received
            await asyncio.sleep(0.05)
        counts = listener.counts
        assert 0 < listener.received <= sent
        assert counts["rate_limited"] > counts["not_utf8"] + counts["not_json"]
        assert counts["accepted"] == 0
        await asyncio.sleep(0.2)  # the bucket refills
        sender.sendto(dumps(valid_obj()), listener.address)
        await wait_received(listener, previous + 1)
        assert listener.counts["accepted"] == 1
        assert not errors


@pytest.mark.asyncio
async def test_close_releases_the_port_and_lifecycle_errors_are_clear() -> None:
    listener = DetectionListener(DetectionInputParams(port=0), clock=clock)
    with pytest.raises(RuntimeError, match="not started"):
        _ = listener.address
    host, port = await listener.start()
    with pytest.raises(RuntimeError, match="already started"):
        await listener.start()
    await listener.close()
    await listener.close()  # idempotent
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, port))  # the port is free again
    finally:
        probe.close()


@pytest.mark.asyncio
async def test_binds_the_configured_address() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    async with DetectionListener(DetectionInputParams(port=port), clock=clock) as listener:
        assert listener.address == ("127.0.0.1", port)


# ---------------------------------------------------------------------------- fuzzing

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=12,
)
FIELDS = ("v", "stamp", "seq", "frame", "position", "normal", "covariance", "normal_std")


def _with(field: str, value: Any) -> bytes:
    o = valid_obj()
    o[field] = value
    return dumps(o)


def _with_component(field: str, index: int, value: Any) -> bytes:
    o = valid_obj()
    o[field][index] = value
    return dumps(o)


random_bytes = st.binary(max_size=MAX_DATAGRAM_BYTES + 100).map(lambda b: (b, None))
random_text = st.text(max_size=200).map(lambda s: (s.encode("utf-8"), None))
wrong_version = st.one_of(
    st.integers().filter(lambda v: v not in (1, 2)),
    st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: v not in (1.0, 2.0)),
    st.text(max_size=5),
    st.booleans(),
    st.none(),
).map(lambda v: (_with("v", v), RejectReason.WRONG_VERSION.value))
non_finite = st.tuples(
    st.sampled_from(["position", "normal"]),
    st.integers(0, 2),
    st.sampled_from([math.nan, math.inf, -math.inf]),
).map(lambda t: (_with_component(*t), RejectReason.NOT_FINITE.value))
non_finite_stamp = st.sampled_from([math.nan, math.inf, -math.inf]).map(
    lambda v: (_with("stamp", v), RejectReason.NOT_FINITE.value)
)
huge = st.tuples(
    st.integers(0, 2),
    st.floats(min_value=1000.5, max_value=1e308) | st.integers(1001, 10**600),
    st.booleans(),
).map(lambda t: (_with_component("position", t[0], -t[1] if t[2] else t[1]), "out_of_range"))
huge_stamp = st.floats(min_value=NOW + 1.0, max_value=1e308).map(
    lambda v: (_with("stamp", v), "stamp_in_future")
)
mutated = st.tuples(st.sampled_from(FIELDS), json_values).map(lambda t: (_with(t[0], t[1]), None))
stamp_offsets = st.floats(min_value=-5.0, max_value=5.0).map(
    lambda dt: (_with("stamp", NOW + dt), None)
)
datagrams = st.lists(
    st.one_of(
        random_bytes,
        random_text,
        wrong_version,
        non_finite,
        non_finite_stamp,
        huge,
        huge_stamp,
        mutated,
        stamp_offsets,
    ),
    min_size=1,
    max_size=25,
)


@pytest.mark.asyncio
@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(datagrams)
async def test_fuzzed_datagrams_never_raise_and_are_counted_by_reason(
    items: list[tuple[bytes, str | None]],
) -> None:
    expected: Counter[str] = Counter()
    for data, reason in items:
        oracle = expected_reason(data)  # decode itself must not raise anything unexpected
        if reason is not None:
            assert oracle == reason, (data[:80], oracle, reason)
        expected[oracle] += 1
    async with listening() as (listener, sender, errors):
        for data, _ in items:
            sender.sendto(data, listener.address)
        await wait_received(listener, len(items))
        counts = listener.counts
        assert counts == {**dict.fromkeys(COUNTER_NAMES, 0), **expected}
        assert counts["internal_error"] == 0
        # and it still works afterwards
        sender.sendto(dumps(valid_obj()), listener.address)
        await wait_received(listener, len(items) + 1)
        assert listener.counts["accepted"] == expected["accepted"] + 1
        assert not errors


# ---------------------------------------------------------------------------- senders


@pytest.mark.asyncio
async def test_senders_outside_the_allowed_networks_are_dropped_unread() -> None:
    params = DetectionInputParams(port=0, allowed_senders=("10.0.0.0/8",))
    async with listening(params) as (listener, sender, errors):
        for seq in range(5):
            sender.sendto(dumps(valid_obj(seq=seq)), listener.address)
        await wait_received(listener, 5)
        assert listener.counts["sender_not_allowed"] == 5 and listener.counts["accepted"] == 0
        assert not errors


@pytest.mark.asyncio
async def test_a_fixed_source_is_the_only_sender_the_kernel_lets_through() -> None:
    camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    camera.bind(("127.0.0.1", 0))
    source = f"127.0.0.1:{camera.getsockname()[1]}"
    try:
        async with listening(DetectionInputParams(port=0, source=source)) as (
            listener,
            other,
            errors,
        ):
            for _ in range(20):
                other.sendto(b"garbage", listener.address)  # another local process
            camera.sendto(dumps(valid_obj(seq=1)), listener.address)
            await wait_received(listener, 1)
            other.sendto(b"garbage", listener.address)
            camera.sendto(dumps(valid_obj(seq=2)), listener.address)
            await wait_received(listener, 2)
            # the other sender's datagrams never reached us: not even counted
            assert listener.received == 2 == listener.counts["accepted"]
            assert not errors
    finally:
        camera.close()


@pytest.mark.asyncio
async def test_a_noisy_sender_is_limited_by_its_own_bucket_not_the_cameras() -> None:
    params = DetectionInputParams(port=0, max_rate=0.01, burst=10)
    camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        async with listening(params) as (listener, noisy, errors):
            for round_ in range(10):
                for _ in range(100):
                    noisy.sendto(b"\x00" * 32, listener.address)
                camera.sendto(dumps(valid_obj(seq=round_)), listener.address)
                await wait_received(listener, 101 * (round_ + 1))  # drained before the next
            counts = listener.counts
            assert counts["accepted"] == 10  # the camera's own bucket: 10 of 10
            assert counts["rate_limited"] == 1000 - 10 and counts["not_json"] == 10
            assert not errors
    finally:
        camera.close()


@pytest.mark.asyncio
async def test_senders_rotating_ports_cannot_evict_the_camera() -> None:
    params = DetectionInputParams(port=0, max_rate=0.01, burst=3, max_senders=2)
    camera = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        async with listening(params) as (listener, _, errors):
            camera.sendto(dumps(valid_obj(seq=0)), listener.address)
            await wait_received(listener, 1)
            for _ in range(20):  # a new source port each time: fresh full buckets
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rotating:
                    rotating.sendto(b"x", listener.address)
            await wait_received(listener, 21)
            for seq in (1, 2):  # the camera's bucket (2 tokens left) survived
                camera.sendto(dumps(valid_obj(seq=seq)), listener.address)
            camera.sendto(dumps(valid_obj(seq=3)), listener.address)  # over its burst
            await wait_received(listener, 24)
            counts = listener.counts
            assert counts["accepted"] == 3 and counts["rate_limited"] == 1
            assert counts["not_json"] == 20
            assert not errors
    finally:
        camera.close()


def test_sender_params_are_validated() -> None:
    cases: list[tuple[dict[str, Any], str]] = [
        ({"allowed_senders": []}, "at least one network"),
        ({"allowed_senders": ["localhost"]}, "not a network"),
        ({"source": "127.0.0.1"}, "IP:PORT"),
        ({"source": "camera:5000"}, "IP literal"),
        ({"source": "192.168.1.2:5000"}, "outside detections.allowed_senders"),
        ({"source": "[::1]:5000"}, "IP version"),
        ({"max_senders": 0}, "max_senders"),
    ]
    for table, message in cases:
        with pytest.raises(ConfigError, match=message):
            DetectionInputParams.from_mapping(table)
    ok = DetectionInputParams.from_mapping({"source": "127.0.0.1:6000"})
    assert ok.source == "127.0.0.1:6000"
