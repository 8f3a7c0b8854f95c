"""The stand-in on the wire: real MAVSDK and real pymavlink against the real Simulation.

Every test binds free loopback ports, and the autouse fixture checks that no vehicle thread and
no socket is left behind.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import os
import random
import struct
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from mavsdk import LogLevel, log_subscribe, log_unsubscribe
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import (
    Attitude,
    AttitudeRate,
    OffboardAsync,
    OffboardError,
    OffboardResult,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink2

from companion.model import rotations
from companion.runtime.px4_param_file import ParamFile
from sitl.px4.mavlink.vehicle import MavlinkVehicle, MavlinkVehicleConfig
from sitl.px4.param_table import load_param_table
from sitl.simulation.runner import DEFAULT_PARAM_FILE, StandIn, create_stand_in, make_setpoint
from sitl.simulation.sim import Simulation
from sitl.vehicle.dynamics import VehicleState
from tests.ports import free_udp_port
from tests.sitl.px4.mavlink.peer import RawClient
from tests.sitl.waits import (
    until,
    until_async,
    until_estimate_ready,
    until_vehicle_time_async,
    vehicle_time,
)

pytestmark = pytest.mark.integration

FILE_PARAMS = ParamFile.load(DEFAULT_PARAM_FILE)
LOSS_TIMEOUT = float(FILE_PARAMS.value("COM_OF_LOSS_T"))


# ------------------------------------------------------------------------------ plumbing
def _socket_count() -> int:
    count = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                count += 1
        except OSError:
            pass
    return count


@pytest.fixture(autouse=True, scope="module")
def _quiet_mavsdk():
    log_subscribe(lambda level, message, file, line: level < LogLevel.ERROR)
    yield
    log_unsubscribe()


@pytest.fixture(autouse=True)
def _no_leftovers():
    sockets = _socket_count()
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        vehicles = [t for t in threading.enumerate() if t.name == "mavlink-vehicle"]
        if not vehicles and _socket_count() <= sockets:
            break
        time.sleep(0.05)
    assert not [t for t in threading.enumerate() if t.name == "mavlink-vehicle"]
    assert _socket_count() <= sockets, "a socket was left open"


@dataclass
class Link:
    stand_in: StandIn
    mavsdk: Mavsdk
    system: Any
    handle: Any
    discovery_time: float
    port: int

    @property
    def status(self):
        return self.stand_in.vehicle.status()


@asynccontextmanager
async def connected(
    config: MavlinkVehicleConfig | None = None, scenario: str = "static", ready: bool = True
) -> AsyncIterator[Link]:
    """A started stand-in (udpout to a free port) and MAVSDK listening there (udpin).

    With ``ready`` it also waits until the stand-in's estimator is initialised (vehicle time),
    so that arming right away is allowed however slowly the simulation runs.
    """
    port = free_udp_port()
    stand_in = create_stand_in(scenario, f"udpout://127.0.0.1:{port}", config=config)
    stand_in.start()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        t0 = time.monotonic()
        handle = await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=5.0)
        assert system is not None, "MAVSDK did not discover the stand-in"
        discovery_time = time.monotonic() - t0
        if ready:
            limit = stand_in.vehicle.config.estimator_init_time
            await until_async(lambda: vehicle_time(stand_in) >= limit, "estimate ready")
        yield Link(stand_in, sdk, system, handle, discovery_time, port)
    finally:
        sdk.destroy()
        stand_in.stop()


async def wait_for(predicate: Callable[[], bool], timeout: float, step: float = 0.01) -> float:
    """Seconds until ``predicate()`` held; AssertionError after ``timeout``."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        await asyncio.sleep(step)
    return time.monotonic() - t0


@pytest.fixture
def udpin_stand_in():
    """A stand-in bound to a free port (udpin) and a raw pymavlink client talking to it."""
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0")
    stand_in.start()
    client = RawClient(stand_in.vehicle.local_address)
    client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))  # register as a peer
    try:
        yield stand_in, client
    finally:
        client.close()
        stand_in.stop()


def _pitch_setpoint_quaternion(start_q, pitch_deg: float) -> np.ndarray:
    a = math.radians(pitch_deg)
    return rotations.multiply(start_q, [math.cos(a / 2), 0.0, math.sin(a / 2), 0.0])


def _angle_between(q1, q2) -> float:
    return math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q1, q2))))))


def _elevation_deg(q) -> float:
    """Angle of the nose above the horizontal [deg] (NED: nose up = negative z)."""
    r = rotations.to_rotation_matrix(np.asarray(q))
    return math.degrees(-math.asin(float(r[2, 0])))


# ------------------------------------------------------------------------------- MAVSDK
@pytest.mark.asyncio
async def test_discovery_arm_offboard_and_45_degree_pitch():
    async with connected() as link:
        assert link.discovery_time < 3.0
        assert await link.system.autopilot_type() == Autopilot.PX4
        assert await link.system.vehicle_type() == Vehicle.SUBMARINE
        action, offboard = ActionAsync(link.system), OffboardAsync(link.system)
        telemetry = TelemetryAsync(link.system)
        await action.arm()
        assert await wait_for(lambda: link.status.armed, 0.5) < 0.5
        start_q = np.array(link.status.quaternion)  # static scenario: level, nose east
        # pitch up 45 deg keeping the heading (yaw 90 deg = east), no thrust
        await offboard.set_attitude(Attitude(0.0, 45.0, 90.0, 0.0))
        await offboard.start()
        t_start = time.monotonic()
        sim_start = link.status.time

        async def offboard_mode() -> None:
            async for mode in telemetry.subscribe_flight_mode():
                if mode == FlightMode.OFFBOARD:
                    return

        await asyncio.wait_for(offboard_mode(), 1.0)
        assert link.status.mode == "OFFBOARD"
        assert await offboard.is_active()

        # follow the attitude through telemetry for 1 s of vehicle time after start()
        samples: list[tuple[float, np.ndarray]] = []
        async for q in telemetry.subscribe_attitude_quaternion():
            samples.append((time.monotonic() - t_start, np.array([q.w, q.x, q.y, q.z])))
            if link.status.time - sim_start >= 1.0:
                break
        desired = _pitch_setpoint_quaternion(start_q, 45.0)
        final_q = samples[-1][1]
        elevations = [_elevation_deg(q) for _, q in samples]
        # the nose rose monotonically (within noise) towards 45 deg, never overshot ...
        assert max(elevations) < 46.0
        assert all(b > a - 0.5 for a, b in itertools.pairwise(elevations))
        # ... reached most of the step within 1 s: PX4's default PD gains (P 4, D 2) give a
        # time constant of about D/P = 0.5 s, so ~80 % of the step after 1 s ...
        assert elevations[-1] > 32.0
        assert _angle_between(final_q, desired) < 13.0
        # ... and only about the pitch axis: heading stays east, no roll
        r = rotations.to_rotation_matrix(final_q)
        assert abs(r[0, 0]) < 0.02 and r[1, 0] > 0.7  # nose in the vertical east plane
        assert abs(r[2, 1]) < 0.02  # body y (right wing) stays horizontal
        # the stand-in applied exactly this setpoint: an offline Simulation with the same
        # setpoint from the same start reaches the same attitude (up to the link latency)
        sim_end = link.status.time
        reference = Simulation(link.stand_in.simulation.scenario)
        reference.reset(VehicleState.at_rest(reference.state.position, start_q))
        reference.step(make_setpoint(desired, np.zeros(3), None), sim_end - sim_start)
        ref_elevation = _elevation_deg(reference.state.quaternion)
        live_elevation = _elevation_deg(link.status.quaternion)
        assert abs(ref_elevation - live_elevation) < 4.0, (ref_elevation, live_elevation)
        await offboard.stop()
        await wait_for(lambda: link.status.mode == "AUTO.LOITER", 1.0)
        await action.disarm()
        await wait_for(lambda: not link.status.armed, 1.0)


@pytest.mark.asyncio
async def test_negative_thrust_through_mavsdk_drives_the_reversible_rotors_backwards():
    """MAVSDK's set_attitude passes a negative thrust_value unchanged (documented 0..1, MAVLink
    allows −1..1 for reversible vehicles); PX4's receiver puts it into thrust_body[0] for a
    submarine, uuv_att_control and the allocator pass it to the CA_R_REV rotors: the stand-in
    spins every motor backwards and the hull moves tail first."""
    async with connected() as link:
        offboard = OffboardAsync(link.system)
        await ActionAsync(link.system).arm()
        start = np.array(link.status.position)
        await offboard.set_attitude(Attitude(0.0, 0.0, 90.0, -0.2))  # level, nose east
        await offboard.start()
        t0 = link.status.time
        await until_vehicle_time_async(link.stand_in, t0 + 0.6)
        speeds = link.stand_in.simulation.state.motor_speeds
        assert np.all(speeds < -0.15 * 50.0)  # u = −0.2 → n = −10 rev/s, all four reversed
        moved = np.array(link.status.position) - start
        assert moved[1] < -0.01 and abs(moved[0]) < 0.01  # backwards: towards west, not aside
        await offboard.stop()


@pytest.mark.asyncio
async def test_attitude_rate_setpoints_are_rate_control():
    """MAVSDK set_attitude_rate: attitude ignored (type_mask 128), body rates followed."""
    async with connected() as link:
        offboard, telemetry = OffboardAsync(link.system), TelemetryAsync(link.system)
        await ActionAsync(link.system).arm()
        # some forward thrust keeps the motors out of the thrust curve's dead band, where
        # differential thrust (the yaw torque) is weak; D-only rate control then tracks
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, 0.2))
        await offboard.start()
        await until_vehicle_time_async(link.stand_in, link.status.time + 1.0)
        rates = await telemetry.attitude_angular_velocity_body()
        assert rates.yaw_rad_s == pytest.approx(math.radians(30.0), rel=0.1)
        assert abs(rates.roll_rad_s) < 0.05 and abs(rates.pitch_rad_s) < 0.05
        assert link.status.mode == "OFFBOARD"


@pytest.mark.asyncio
async def test_start_without_setpoint_is_refused_by_mavsdk_and_by_the_vehicle():
    async with connected() as link:
        offboard = OffboardAsync(link.system)
        with pytest.raises(OffboardError) as info:
            await offboard.start()
        assert info.value.result == OffboardResult.NO_SETPOINT_SET
        assert link.status.mode == "AUTO.LOITER"
    # the vehicle's own rule (PX4): DO_SET_MODE offboard without a setpoint stream is rejected
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0")
    stand_in.start()
    client = RawClient(stand_in.vehicle.local_address)
    try:
        ack = client.command(176, 1, 6, 0)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
        assert stand_in.vehicle.status().mode == "AUTO.LOITER"
    finally:
        client.close()
        stand_in.stop()


@pytest.mark.asyncio
@pytest.mark.parametrize(
    ("action", "mode", "armed"), [(5, "AUTO.LOITER", True), (7, "AUTO.LOITER", False)]
)
async def test_offboard_loss_applies_com_obl_rc_act(action, mode, armed):
    async with connected() as link:
        param = ParamAsync(link.system)
        await param.set_param_int("COM_OBL_RC_ACT", action)
        assert link.stand_in.vehicle.params.value("COM_OBL_RC_ACT") == action
        offboard, act = OffboardAsync(link.system), ActionAsync(link.system)
        await act.arm()
        await offboard.set_attitude(Attitude(0.0, 0.0, 90.0, 0.0))
        await offboard.start()
        await wait_for(lambda: link.status.mode == "OFFBOARD", 5.0)
        # past COM_OF_LOSS_T of vehicle time: the 20 Hz stream keeps it in offboard
        await until_vehicle_time_async(link.stand_in, link.status.time + LOSS_TIMEOUT + 0.2)
        assert link.status.mode == "OFFBOARD"
        # the companion goes silent: MAVSDK's link is removed, setpoints stop
        await link.mavsdk.remove_connection(link.handle)
        t_silent = link.status.time
        await wait_for(lambda: link.status.mode != "OFFBOARD", LOSS_TIMEOUT + 10.0, step=0.001)
        t_loss = link.status.time
        # failsafe after COM_OF_LOSS_T (since the last setpoint, <= 50 ms before t_silent)
        assert LOSS_TIMEOUT - 0.06 <= t_loss - t_silent <= LOSS_TIMEOUT + 0.1
        assert link.status.mode == mode
        assert link.status.armed is armed
        assert link.status.offboard_losses == 1


@pytest.mark.asyncio
async def test_parameters_round_trip_and_persist_for_the_run():
    async with connected() as link:
        param = ParamAsync(link.system)
        all_params = await param.get_all_params()
        floats = {p.name: p.value for p in all_params.float_params}
        ints = {p.name: p.value for p in all_params.int_params}
        # the stand-in serves exactly the parameters px4_params/ defines, typed as there
        for p in FILE_PARAMS.params():
            table = ints if p.type.is_integer else floats
            assert p.name in table, p.name
            assert math.isclose(table[p.name], p.value, rel_tol=1e-6, abs_tol=1e-9), p.name
        assert len(floats) + len(ints) == len(FILE_PARAMS)

        assert await param.get_param_float("UUV_PITCH_D") == pytest.approx(2.0)
        await param.set_param_float("UUV_PITCH_D", 0.75)
        assert await param.get_param_float("UUV_PITCH_D") == pytest.approx(0.75)
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
        # live: the simulation's attitude controller uses the new gain at once
        assert link.stand_in.simulation.gains.pitch_d == pytest.approx(0.75)
        # refused values keep the old one (negative gain; wrong type)
        with pytest.raises(ParamError):
            await param.set_param_float("UUV_PITCH_P", -1.0)
        with pytest.raises(ParamError):
            await param.set_param_int("UUV_PITCH_P", 3)
        assert await param.get_param_float("UUV_PITCH_P") == pytest.approx(8.0)
        assert link.stand_in.simulation.gains.pitch_p == pytest.approx(8.0)

        # persist for the run: the client goes away, a fresh MAVSDK instance on the same
        # port (a restarted companion) reads the changed values
        await link.mavsdk.remove_connection(link.handle)
        sdk2 = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await sdk2.add_any_connection(f"udpin://127.0.0.1:{link.port}")
            system2 = await sdk2.first_autopilot(timeout_s=3.0)
            assert system2 is not None
            param2 = ParamAsync(system2)
            assert await param2.get_param_float("UUV_PITCH_D") == pytest.approx(0.75)
            assert await param2.get_param_int("COM_OBL_RC_ACT") == 4
        finally:
            sdk2.destroy()


@pytest.mark.asyncio
async def test_arming_denied_while_a_prearm_check_fails():
    config = MavlinkVehicleConfig(estimator_init_time=60.0)
    async with connected(config, ready=False) as link:
        action = ActionAsync(link.system)
        with pytest.raises(ActionError) as info:
            await action.arm()
        assert info.value.result == ActionResult.COMMAND_DENIED
        assert not link.status.armed
        # 21196 in param2 skips the checks, as in PX4. (MAVSDK 4.1's arm_force() sends
        # param1 = 0, a forced *disarm*, so the force-arm goes through pymavlink here.)
        client = RawClient(link.stand_in.vehicle.local_address)
        try:
            client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
            ack = client.command(400, 1, 21196, math.nan)
            assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
            await wait_for(lambda: link.status.armed, 0.5)
            ack = client.command(400, 0, 21196)
            assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
            await wait_for(lambda: not link.status.armed, 0.5)
        finally:
            client.close()


# ------------------------------------------------------------------------ raw pymavlink
def test_every_command_is_acknowledged(udpin_stand_in):
    stand_in, client = udpin_stand_in
    results = {
        "unsupported takeoff": (client.command(22), mavlink2.MAV_RESULT_UNSUPPORTED),
        "unsupported user cmd": (client.command(31000, 1, 2), mavlink2.MAV_RESULT_UNSUPPORTED),
        "autopilot version": (client.command(512, 148), mavlink2.MAV_RESULT_ACCEPTED),
        "home position": (client.command(512, 242), mavlink2.MAV_RESULT_ACCEPTED),
        "unknown message": (client.command(512, 9999), mavlink2.MAV_RESULT_UNSUPPORTED),
        "capabilities": (client.command(520, 1), mavlink2.MAV_RESULT_ACCEPTED),
        "hold (compid 0)": (client.command(176, 1, 4, 3, target=(1, 0)), 0),
        "bad base mode": (client.command(176, 0, 4, 3), mavlink2.MAV_RESULT_UNSUPPORTED),
        "disarm": (client.command(400, 0), mavlink2.MAV_RESULT_ACCEPTED),
        "arm with NaN": (client.command(400, math.nan), mavlink2.MAV_RESULT_DENIED),
    }
    for name, (ack, expected) in results.items():
        assert ack is not None, f"{name}: no COMMAND_ACK"
        assert ack.result == expected, name
        assert (ack.target_system, ack.target_component) == (245, 190), name
    version = client.receive(lambda m: m.get_type() == "AUTOPILOT_VERSION", 0.1)
    capability = client.command(512, 148) and client.receive(
        lambda m: m.get_type() == "AUTOPILOT_VERSION", 1.0
    )
    assert version is not None or capability is not None
    msg = capability or version
    assert msg.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert msg.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    # COMMAND_INT gets its ACK too
    client.send(client.mav.command_int_encode(1, 1, 0, 176, 0, 0, 1, 4, 3, 0, 0, 0, 0))
    ack = client.receive(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    # commands for another system or component: silence, and nothing happens
    assert client.command(400, 1, target=(42, 1), timeout=0.3) is None
    assert client.command(400, 1, target=(1, 77), timeout=0.3) is None
    assert not stand_in.vehicle.status().armed
    assert stand_in.vehicle.status().counters.ignored >= 2


def test_heartbeat_and_streams_follow_px4_and_set_message_interval(udpin_stand_in):
    stand_in, client = udpin_stand_in
    hb = client.receive(lambda m: m.get_type() == "HEARTBEAT", 1.5)
    assert hb is not None
    assert (hb.type, hb.autopilot) == (mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER
    assert hb.system_status == mavlink2.MAV_STATE_STANDBY
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    # arm (the estimate is ready 0.5 s of vehicle time after start) -> ACTIVE, SAFETY_ARMED
    until_estimate_ready(stand_in)
    ack = client.command(400, 1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    hb = client.receive(lambda m: m.get_type() == "HEARTBEAT", 0.2)
    assert hb is not None and hb.base_mode & 128 and hb.system_status == 4
    # ODOMETRY at 50 Hz by default; 10 Hz after SET_MESSAGE_INTERVAL(331, 100 ms)
    odometry = _count(client, "ODOMETRY", 1.0)
    assert 40 <= len(odometry) <= 60
    ack = client.command(511, 331, 100_000)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert 7 <= len(_count(client, "ODOMETRY", 1.0)) <= 13
    odo = odometry[-1]
    assert (odo.frame_id, odo.child_frame_id) == (1, 12)  # LOCAL_NED, BODY_FRD
    status = stand_in.vehicle.status()
    assert np.allclose([odo.x, odo.y, odo.z], status.position, atol=0.05)
    ack = client.command(511, 331, -1)  # disable
    assert ack is not None and ack.result == 0
    assert _count(client, "ODOMETRY", 0.3) == []
    assert client.command(511, 12345, 1000).result == mavlink2.MAV_RESULT_UNSUPPORTED


def _handled_everything_sent(client: RawClient) -> None:
    """Return once the vehicle answered a PING sent after everything else: it reads its socket
    in order, so every earlier datagram it received has been handled by then."""
    seq = random.randrange(1, 2**31)

    def answered() -> bool:
        client.send(client.mav.ping_encode(0, seq, 0, 0))  # again, if UDP dropped the last
        pong = client.receive(lambda m: m.get_type() == "PING" and m.seq == seq, 0.2)
        return pong is not None

    until(answered, "the PING sent after the burst answered")


def _count(client: RawClient, kind: str, duration: float) -> list[Any]:
    out: list[Any] = []
    deadline = time.monotonic() + duration
    while time.monotonic() < deadline:
        msg = client.receive(lambda m: m.get_type() == kind, max(0.0, deadline - time.monotonic()))
        if msg is not None:
            out.append(msg)
    return out


def _garbage(rng: random.Random) -> list[bytes]:
    """Datagrams that are not valid MAVLink for the stand-in."""
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    good = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    header = struct.pack("<BBBBBBBHB", 0xFD, 4, 0, 0, 7, 245, 190, 0xFFFF, 0xFF)  # msg 16M
    unknown_id = header + b"\x01\x02\x03\x04" + b"\x00\x00"
    return [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))),
        good[: len(good) // 2],  # truncated
        bytes(bad_crc),
        unknown_id,
        b"\xfd" * 100,
        b"",
        bytes(200),
    ]


def test_malformed_unknown_wrong_target_and_a_flood_leave_it_running(udpin_stand_in):
    stand_in, client = udpin_stand_in
    rng = random.Random(7)
    for datagram in _garbage(rng):
        client.send_raw(datagram)
    # valid frames with nonsense: NaN setpoint, zero quaternion, wrong targets
    mav = client.mav
    client.send(mav.set_attitude_target_encode(0, 1, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5))
    client.send(mav.set_attitude_target_encode(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5))
    client.send(mav.param_set_encode(42, 1, b"UUV_PITCH_P", 9.0, 9))
    client.send(mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 9.0, 9))
    client.send(mav.param_set_encode(1, 1, b"UUV_PITCH_P", math.inf, 9))
    # a flood of 10,000 messages: heartbeats, wrong-target commands, garbage, param reads
    flood = []
    for i in range(10_000):
        kind = i % 4
        if kind == 0:
            flood.append(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
        elif kind == 1:
            flood.append(mav.command_long_encode(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        elif kind == 2:
            flood.append(bytes(rng.getrandbits(8) for _ in range(24)))
        else:
            flood.append(mav.param_request_read_encode(1, 1, b"UUV_ROLL_P", -1).pack(mav))
    t0, sim_t0 = time.monotonic(), stand_in.vehicle.status().time
    for k in range(0, len(flood), 200):
        for datagram in flood[k : k + 200]:
            client.send_raw(datagram)
        time.sleep(0.002)  # let the kernel buffer drain a little; still ~0.1-0.3 s in all
    flood_time = time.monotonic() - t0
    _handled_everything_sent(client)
    status = stand_in.vehicle.status()
    assert stand_in.vehicle.running and status.error is None
    assert status.counters.handler_errors == 0, status.last_handler_error
    assert status.counters.malformed >= 7
    # the wrong-target commands (a quarter of the flood) were ignored, none executed; the
    # kernel drops part of a 10,000-datagram burst, more on a loaded machine (2,887 of them
    # arrived once), so the count is taken against what arrived
    assert status.counters.received >= 1000
    assert status.counters.ignored >= 0.2 * status.counters.received
    assert not status.armed
    assert stand_in.vehicle.params.value("UUV_PITCH_P") == pytest.approx(8.0)
    # the physics kept real time through the flood (vehicle time vs wall time)
    realtime = (status.time - sim_t0) / (time.monotonic() - t0)
    assert realtime > 0.8, f"vehicle time fell behind during a {flood_time:.2f} s flood"
    # and it still answers: a command, a parameter read, heartbeats
    client.drain()
    ack = client.command(31000)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED
    client.send(mav.param_request_read_encode(1, 1, b"UUV_YAW_D", -1))
    value = client.receive(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "UUV_YAW_D")
    assert value is not None and value.param_value == pytest.approx(2.0)
    assert client.receive(lambda m: m.get_type() == "HEARTBEAT", 1.5) is not None


def test_message_interval_query_and_flight_termination(udpin_stand_in):
    stand_in, client = udpin_stand_in
    ack = client.command(510, 331)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    interval = client.receive(lambda m: m.get_type() == "MESSAGE_INTERVAL")
    assert interval is not None and (interval.message_id, interval.interval_us) == (331, 20000)
    assert client.command(510, 4242).result == mavlink2.MAV_RESULT_UNSUPPORTED
    until_estimate_ready(stand_in)
    assert client.command(400, 1).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.command(185, 1).result == mavlink2.MAV_RESULT_ACCEPTED
    hb = client.receive(lambda m: m.get_type() == "HEARTBEAT", 0.5)
    assert hb is not None and hb.system_status == mavlink2.MAV_STATE_FLIGHT_TERMINATION
    assert not hb.base_mode & 128 and not stand_in.vehicle.status().armed
    ack = client.command(400, 1)  # no re-arming after termination (until a restart)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED


def test_ping_timesync_and_system_time_are_answered(udpin_stand_in):
    _, client = udpin_stand_in
    client.send(client.mav.ping_encode(123456, 9, 0, 0))
    pong = client.receive(lambda m: m.get_type() == "PING")
    assert pong is not None and (pong.time_usec, pong.seq) == (123456, 9)
    assert (pong.target_system, pong.target_component) == (245, 190)
    client.send(client.mav.timesync_encode(0, 987654321))
    sync = client.receive(lambda m: m.get_type() == "TIMESYNC")
    assert sync is not None and sync.ts1 == 987654321 and sync.tc1 > 0
    system_time = client.receive(lambda m: m.get_type() == "SYSTEM_TIME", 1.5)
    assert system_time is not None and abs(system_time.time_unix_usec / 1e6 - time.time()) < 1.0


def test_param_protocol_list_and_read_by_index(udpin_stand_in):
    _, client = udpin_stand_in
    client.send(client.mav.param_request_list_encode(1, 1))
    seen: dict[int, Any] = {}
    deadline = time.monotonic() + 2.0
    while len(seen) < len(FILE_PARAMS) and time.monotonic() < deadline:
        msg = client.receive(lambda m: m.get_type() == "PARAM_VALUE", 0.5)
        if msg is not None:
            seen[msg.param_index] = msg
    assert sorted(seen) == list(range(len(FILE_PARAMS)))
    assert all(m.param_count == len(FILE_PARAMS) for m in seen.values())
    by_name = {m.param_id: m for m in seen.values()}
    autostart = by_name["SYS_AUTOSTART"]
    assert autostart.param_type == 6
    # INT32 encoded bytewise (PX4): the float's bytes are the int's bytes
    assert struct.unpack("<i", struct.pack("<f", autostart.param_value))[0] == 60001
    client.send(client.mav.param_request_read_encode(1, 1, b"", 3))
    msg = client.receive(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == 3)
    assert msg is not None and msg.param_id == FILE_PARAMS.names()[3]


def test_a_failing_model_stops_the_loop_and_stop_reports_it():
    """Unit test with a fake model: an exception in the physics must not vanish silently."""

    class Exploding:
        def __init__(self) -> None:
            self.time = 0.0
            self.world = None
            self.state = VehicleState.at_rest((1.0, 1.0, 1.0))

        def step(self, setpoint: Any, dt: float) -> None:
            self.time += dt
            if self.time > 0.1:
                raise FloatingPointError("diverged")

    vehicle = MavlinkVehicle(
        Exploding(), load_param_table(DEFAULT_PARAM_FILE), make_setpoint, "udpin://127.0.0.1:0"
    )
    vehicle.start()
    deadline = time.monotonic() + 2.0
    while vehicle.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not vehicle.running
    assert "diverged" in (vehicle.status().error or "")
    with pytest.raises(RuntimeError, match="diverged"):
        vehicle.stop()


_NASTY_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1.0, -1.0, 21196.0)
_HANDLED = (
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_ATTITUDE_TARGET",
    "PARAM_SET",
    "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST",
    "PING",
    "TIMESYNC",
)


def _random_message(rng: random.Random, cls: Any, param_names: list[str]) -> Any:
    """An instance of pymavlink message class ``cls`` with hostile field values."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    values = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if kind == "char":
            text = rng.choice([*param_names, "", "X" * 16, "\x00BAD"])
            values.append(text.encode("ascii")[: n or 1])
            continue

        def one(kind: str = kind, name: str = name) -> float | int:
            if kind in ("float", "double"):
                return rng.choice([*_NASTY_FLOATS, rng.uniform(-1e6, 1e6)])
            if name == "target_system":
                return rng.choice([1, 1, 1, 0, 42])
            if name == "target_component":
                return rng.choice([1, 0, 7])
            if name == "command":
                return rng.choice([400, 176, 512, 511, 510, 519, 520, 410, 185, 22, 0, 65535])
            bits = {"uint8_t": 8, "int8_t": 8, "uint16_t": 16, "int16_t": 16}.get(kind, 32)
            if kind.startswith("uint"):
                return rng.randrange(2**bits) if kind != "uint64_t" else rng.randrange(2**63)
            return rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))

        values.append([one() for _ in range(n)] if n else one())
    return cls(*values)


def test_fuzzed_messages_with_hostile_fields_never_break_a_handler(udpin_stand_in):
    stand_in, client = udpin_stand_in
    rng = random.Random(11)
    names = [p.name for p in FILE_PARAMS.params()]
    classes = {cls.msgname: cls for cls in mavlink2.mavlink_map.values()}
    handled = [classes[name] for name in _HANDLED]
    others = [c for c in classes.values() if c.msgname not in _HANDLED]
    for i in range(3000):
        cls = rng.choice(handled) if i % 3 else rng.choice(others)
        try:
            msg = _random_message(rng, cls, names)
            data = msg.pack(client.mav)
        except Exception:  # pymavlink cannot pack some random combinations: skip those
            continue
        client.send_raw(data)
        if i % 200 == 0:
            time.sleep(0.005)  # pacing the sender (the kernel buffer), not a wait on the vehicle
    _handled_everything_sent(client)
    status = stand_in.vehicle.status()
    assert stand_in.vehicle.running and status.error is None
    assert status.counters.handler_errors == 0, status.last_handler_error
    assert status.counters.commands > 100  # hostile commands got their ACKs
    client.drain()
    client.send(client.mav.param_request_read_encode(1, 1, b"MAV_SYS_ID", -1))
    assert client.receive(lambda m: m.get_type() == "PARAM_VALUE", 1.0) is not None
