"""On-board safety against the stand-in over real MAVSDK: the control-loop watchdog, systemd
notify, one instance per link, arming only with a confirmed ring, the PX4 preflight.

Each test runs the stand-in in this process (its own thread) on free loopback ports. Waits are
on states (the stand-in's mode, events in the run log, datagrams on our socket), bounded by
generous deadlines; the only deliberate wall-clock delay is the stall under test itself.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from companion.runtime.config import CompanionConfig
from companion.runtime.instance_lock import InstanceLock
from companion.runtime.px4_param_file import ParamFile
from companion.runtime.sd_notify import SystemdNotifier
from companion.runtime.service import run_service
from companion.runtime.step_log import read_jsonl
from companion.tools.params_tool import ParamLink
from sitl.simulation.runner import DEFAULT_PARAM_FILE, create_stand_in
from tests.ports import free_udp_port

pytestmark = pytest.mark.integration


def make_config(mav_port: int, det_port: int, lock_dir: Path, **service: object):
    base = CompanionConfig()
    return dataclasses.replace(
        base,
        link=dataclasses.replace(base.link, url=f"udpin://127.0.0.1:{mav_port}"),
        detections=dataclasses.replace(base.detections, port=det_port),
        mission=dataclasses.replace(base.mission, timeout=20.0),
        service=dataclasses.replace(base.service, lock_directory=str(lock_dir), **service),
    )


@pytest.fixture
def ports():
    return free_udp_port(), free_udp_port()


@pytest.fixture
def stand_in(ports):
    mav_port, det_port = ports
    s = create_stand_in(
        "default", f"udpout://127.0.0.1:{mav_port}", detections_url=f"udp://127.0.0.1:{det_port}"
    )
    s.start()
    try:
        yield s
    finally:
        s.stop()


def events(run_dir: Path) -> list[dict]:
    return read_jsonl(run_dir / "events.jsonl")


def names(run_dir: Path) -> list[str]:
    return [e["event"] for e in events(run_dir)]


async def until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


class ModeRecorder(threading.Thread):
    """Records when the stand-in's mode/arming changes (a measurement, not a synchronisation)."""

    def __init__(self, stand_in) -> None:
        super().__init__(daemon=True)
        self.stand_in = stand_in
        self.changes: list[tuple[float, str, bool]] = []
        self.done = threading.Event()

    def run(self) -> None:
        last = None
        while not self.done.is_set():
            s = self.stand_in.vehicle.status()
            if (s.mode, s.armed) != last:
                last = (s.mode, s.armed)
                self.changes.append((time.monotonic(), s.mode, s.armed))
            self.done.wait(0.001)

    def first_after(self, t0: float, predicate) -> float | None:
        for t, mode, armed in self.changes:
            if t >= t0 and predicate(mode, armed):
                return t
        return None


class NotifySocket:
    """A systemd-like notify socket of our own (AF_UNIX datagram) that collects messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def close(self) -> None:
        self._done.set()
        self._thread.join()
        self.sock.close()

    def lines(self) -> list[str]:
        return [line for _, m in self.messages for line in m.split("\n")]


@pytest.mark.asyncio
async def test_a_stalled_control_loop_makes_the_vehicle_safe_and_stops_the_systemd_pings(
    stand_in, ports, tmp_path
):
    config = make_config(*ports, tmp_path)
    notify = NotifySocket(tmp_path / "notify.sock")
    notifier = SystemdNotifier(str(notify.path), watchdog_usec=400_000)  # WatchdogSec=0.4s
    recorder = ModeRecorder(stand_in)
    recorder.start()
    stall = {"start": 0.0}

    async def stall_when_tracking() -> None:
        await until(lambda: stand_in.vehicle.status().mode == "OFFBOARD", 30, "offboard")
        await until(lambda: "tracking" in " ".join(notify.lines()), 10, "tracking")
        stall["start"] = time.monotonic()
        time.sleep(1.5)  # the stall under test: the whole event loop blocks for 1.5 s

    staller = asyncio.get_running_loop().create_task(stall_when_tracking())
    run_dir = tmp_path / "run"
    try:
        summary = await asyncio.wait_for(
            run_service(config, run_directory=run_dir, notifier=notifier), 60
        )
        await staller
    finally:
        recorder.done.set()
        recorder.join()
        notify.close()
    t0 = stall["start"]
    left = recorder.first_after(t0, lambda mode, armed: mode != "OFFBOARD")
    disarmed = recorder.first_after(t0, lambda mode, armed: not armed)
    assert left is not None and disarmed is not None, recorder.changes
    reaction = left - t0
    print(
        f"\nwatchdog: offboard left {reaction * 1e3:.0f} ms, disarmed {(disarmed - t0) * 1e3:.0f} "
        f"ms after the stall began (limit {config.watchdog.timeout} s); "
        f"watchdog's own reaction {summary.watchdog['reaction_time'] * 1e3:.0f} ms"
    )
    # out of offboard and disarmed while the loop was still stalled, well before
    # PX4's COM_OF_LOSS_T (which MAVSDK's 20 Hz re-send would keep from firing anyway)
    assert reaction < config.watchdog.timeout + 0.25
    assert disarmed - t0 < 1.5
    assert summary.reason.startswith("watchdog: no control step for"), summary.reason
    assert summary.watchdog["stall"] > config.watchdog.timeout
    tripped = [e for e in events(run_dir) if e["event"] == "watchdog_tripped"]
    assert len(tripped) == 1
    assert tripped[0]["actions"] == {
        "neutral_setpoint": "ok",
        "offboard_stopped": "ok",
        "disarmed": "ok",
    }
    # every step the loop produced is in the log; nothing was sent after the trip
    assert len(read_jsonl(run_dir / "steps.jsonl")) == summary.steps
    status = stand_in.vehicle.status()
    assert not status.armed and status.mode != "OFFBOARD"
    # systemd saw READY, the phase, pings from the control loop — and none during the stall
    lines = notify.lines()
    assert "READY=1" in lines and "STOPPING=1" in lines
    assert lines.index("READY=1") < lines.index("STATUS=arming")
    assert "STATUS=offboard: tracking" in lines
    pings = [t for t, m in notify.messages if m == "WATCHDOG=1"]
    assert len([t for t in pings if t < t0]) >= 3
    assert not [t for t in pings if t0 + 0.05 < t < t0 + 1.5]


@pytest.mark.asyncio
async def test_the_service_waits_disarmed_until_the_ring_is_confirmed(ports, tmp_path):
    """No camera at first: announced once a second, never armed; timeout ends it disarmed."""
    mav_port, det_port = ports
    with create_stand_in("default", f"udpout://127.0.0.1:{mav_port}") as stand_in:  # no camera
        config = make_config(mav_port, det_port, tmp_path, ring_wait_timeout=2.5)
        notify = NotifySocket(tmp_path / "notify.sock")
        armed_ever = False

        async def watch() -> None:
            nonlocal armed_ever
            while True:
                armed_ever |= stand_in.vehicle.status().armed
                await asyncio.sleep(0.01)

        watcher = asyncio.get_running_loop().create_task(watch())
        try:
            summary = await asyncio.wait_for(
                run_service(
                    config,
                    run_directory=tmp_path / "run",
                    notifier=SystemdNotifier(str(notify.path)),
                ),
                30,
            )
        finally:
            watcher.cancel()
            notify.close()
    assert not armed_ever
    statuses = [line for line in notify.lines() if line.startswith("STATUS=waiting disarmed")]
    assert statuses == [
        f"STATUS=waiting disarmed for the ring: track NONE, {s} s" for s in (0, 1, 2)
    ]
    assert summary.steps == 0 and "no confirmed ring track within 2.5 s" in summary.reason
    got = names(tmp_path / "run")
    assert got.count("waiting_for_ring") == 3  # t = 0, 1, 2 s
    assert "armed" not in got and "offboard_started" not in got
    assert got.index("preflight") < got.index("waiting_for_ring")
    waits = [e["waited"] for e in events(tmp_path / "run") if e["event"] == "waiting_for_ring"]
    assert [round(w) for w in waits] == [0, 1, 2]


@pytest.mark.asyncio
async def test_arming_comes_after_the_confirmed_track(stand_in, ports, tmp_path):
    config = make_config(*ports, tmp_path)
    stop = asyncio.Event()
    run_dir = tmp_path / "run"

    async def stop_once_tracking() -> None:
        await until(lambda: stand_in.vehicle.status().mode == "OFFBOARD", 30, "offboard")
        steps = run_dir / "steps.jsonl"  # and one control step written (flushed once a second)
        await until(lambda: steps.exists() and steps.stat().st_size > 0, 30, "a logged step")
        stop.set()

    stopper = asyncio.get_running_loop().create_task(stop_once_tracking())
    summary = await asyncio.wait_for(run_service(config, stop=stop, run_directory=run_dir), 60)
    await stopper
    got = names(run_dir)
    assert got.index("ring_confirmed") < got.index("armed") < got.index("offboard_started")
    assert summary.reason == "stopped (signal)"
    first_step = read_jsonl(run_dir / "steps.jsonl")[0]
    assert first_step["track"] == "CONFIRMED"
    # run log header and the PX4 clock of every step
    header = json.loads((run_dir / "header.json").read_text())
    assert header["version"] and header["host"] == socket.gethostname()
    assert len(header["config_sha256"]) == 64 and header["git_commit"]
    assert abs(header["px4_boot_time"] - (time.time() - stand_in.vehicle.status().time)) < 1.0
    steps = read_jsonl(run_dir / "steps.jsonl")
    px4 = [s["px4_time"] for s in steps]
    assert all(b >= a for a, b in itertools.pairwise(px4)) and px4[0] > 0
    assert events(run_dir)[0]["event"] == "header"


def _modified_params(tmp_path: Path, **values: float) -> Path:
    params = ParamFile.load(DEFAULT_PARAM_FILE)
    for name, value in values.items():
        params.set(name, value)
    path = tmp_path / "vehicle.params"
    params.save(path)
    return path


def _hippo_run(config: CompanionConfig, tmp_path: Path, *extra: str, env=None):
    config_file = tmp_path / "companion.toml"
    config_file.write_text(config.to_toml())
    return subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(config_file), *extra],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )


def test_wrong_px4_parameters_refuse_arming_with_exit_2(ports, tmp_path):
    """PX4's default UUV_THRUST_SAT (0.1) would clamp every thrust into the dead band."""
    mav_port, det_port = ports
    param_file = _modified_params(tmp_path, UUV_THRUST_SAT=0.1)
    with create_stand_in(
        "default",
        f"udpout://127.0.0.1:{mav_port}",
        detections_url=f"udp://127.0.0.1:{det_port}",
        param_file=param_file,
    ) as stand_in:
        config = make_config(mav_port, det_port, tmp_path)
        done = _hippo_run(config, tmp_path, "--run-dir", str(tmp_path / "run"))
        assert not stand_in.vehicle.status().armed
    assert done.returncode == 2, done.stderr
    refusal = [line for line in done.stderr.splitlines() if "refusing to arm" in line]
    assert len(refusal) == 1
    assert "UUV_THRUST_SAT: vehicle 0.1" in refusal[0] and "expected 1.0" in refusal[0]
    assert "UUV_TORQUE_SAT" not in refusal[0]  # only the offending ones
    got = names(tmp_path / "run")
    assert "preflight" in got and "armed" not in got and "offboard_started" not in got


@pytest.mark.asyncio
async def test_a_parameter_changed_on_the_vehicle_fails_the_preflight_unless_skipped(
    ports, tmp_path
):
    mav_port, det_port = ports
    with create_stand_in("default", f"udpout://127.0.0.1:{mav_port}") as stand_in:
        vehicle_port = stand_in.vehicle.local_address[1]
        async with ParamLink(f"udpout://127.0.0.1:{vehicle_port}") as ground_station:
            await ground_station.param.set_param_float("UUV_PITCH_P", 2.0)
            await ground_station.param.set_param_int("COM_OBL_RC_ACT", 6)  # terminate
        config = make_config(mav_port, det_port, tmp_path, ring_wait_timeout=1.0)
        summary = await asyncio.wait_for(run_service(config, run_directory=tmp_path / "a"), 30)
        assert summary.reason.startswith("preflight failed"), summary.reason
        assert "UUV_PITCH_P: vehicle 2.0, expected 8.0" in summary.reason
        assert "COM_OBL_RC_ACT: vehicle 6, expected 5" in summary.reason
        assert summary.preflight is not None and not summary.preflight["ok"]
        assert {o["name"] for o in summary.preflight["offending"]} == {
            "UUV_PITCH_P",
            "COM_OBL_RC_ACT",
        }
        # the override: the service goes on to wait for the ring (none here: no camera)
        skipped = dataclasses.replace(
            config, preflight=dataclasses.replace(config.preflight, enabled=False)
        )
        summary = await asyncio.wait_for(run_service(skipped, run_directory=tmp_path / "b"), 30)
        assert "no confirmed ring track" in summary.reason
        assert "preflight_skipped" in names(tmp_path / "b")
        assert not stand_in.vehicle.status().armed


def test_a_second_instance_on_the_same_link_exits_1_touching_nothing(stand_in, ports, tmp_path):
    mav_port, det_port = ports
    config = make_config(mav_port, det_port, tmp_path)
    run_dir = tmp_path / "second"
    with InstanceLock(f"udpin://0.0.0.0:{mav_port}", tmp_path):  # the first instance
        done = _hippo_run(config, tmp_path, "--run-dir", str(run_dir))
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "already serves link" in lines[0] and str(os.getpid()) in lines[0]
    assert not run_dir.exists()
    assert stand_in.vehicle.status().peers == 0 and not stand_in.vehicle.status().armed
    # the detection port was never bound
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", det_port))
    finally:
        probe.close()


def test_hippo_run_refuses_a_used_run_directory_with_exit_2(ports, tmp_path):
    run_dir = tmp_path / "used"
    run_dir.mkdir()
    (run_dir / "steps.jsonl").write_text('{"step": 1}\n')
    done = _hippo_run(make_config(*ports, tmp_path), tmp_path, "--run-dir", str(run_dir))
    assert done.returncode == 2
    assert "already holds a run" in done.stderr.strip().splitlines()[-1]
    assert sorted(p.name for p in run_dir.iterdir()) == ["steps.jsonl"]
    assert (run_dir / "steps.jsonl").read_text() == '{"step": 1}\n'
