"""``hippo sitl``: the stand-in assembled and run — simulation, PX4-like MAVLink endpoint, camera.

:func:`create_stand_in` builds the pieces (also used by tests and the demo):

- :class:`sitl.simulation.sim.Simulation` for the scenario (tank, ring motion, obstacles, start
  state), its attitude controller fed with the *live* PX4 parameters (UUV_* gains: a PARAM_SET takes
  effect at the next control step; invalid values are refused and keep the old value);
- :class:`sitl.px4.mavlink.vehicle.MavlinkVehicle` serving the parameters of ``px4_params/``;
- optionally :class:`sitl.sensors.camera.SimulatedCamera` sending ring detections to a UDP address,
  stamped on the wall clock (``time.time()`` at start + vehicle time);
- optionally (``--video tcp://HOST:PORT``) :class:`sitl.sensors.rendered_camera.RenderedCamera`
  rendering the camera's frames (the stand-in camera's calibration ``camera_sim_640x480.yaml``,
  the shipped marker layout) and serving them as a YUV4MPEG2 stream for ``hippo detect``.

:func:`run` is the command: it prints one status line a second and stops cleanly on Ctrl-C,
SIGTERM or after ``--duration`` seconds.

``--speed`` scales vehicle time only. The offboard watchdog (``COM_OF_LOSS_T``) runs on vehicle
time, so a companion must stream setpoints faster than ``speed / COM_OF_LOSS_T`` per wall
second (MAVSDK's own 20 Hz resend alone keeps offboard alive up to ``speed`` ≈ 10 with the
shipped 0.5 s).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from companion.params import ConfigError, load_toml, section_from_mapping
from px4_params import param_file
from sitl.px4.attitude_control import PX4_NAMES, AttitudeGains
from sitl.px4.mavlink.vehicle import MavlinkVehicle, MavlinkVehicleConfig
from sitl.px4.param_table import ParamTable, load_param_table
from sitl.sensors.camera import CameraParams, SimulatedCamera, parse_detection_url
from sitl.sensors.rendered_camera import RenderedCamera, VideoStream, parse_video_url
from sitl.simulation.scenario import Scenario, load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation, StepReport

DEFAULT_PARAM_FILE = param_file()
"""The HippoCampus parameter set the stand-in serves by default."""


@dataclass(frozen=True)
class SitlConfig:
    """``hippo sitl --config FILE``: optional tables ``[mavlink]`` and ``[camera]``."""

    mavlink: MavlinkVehicleConfig = field(default_factory=MavlinkVehicleConfig)
    camera: CameraParams = field(default_factory=CameraParams)

    @classmethod
    def from_toml(cls, path: str | Path) -> SitlConfig:
        """Load and validate; ConfigError names the file and ``sitl.<table>.<key>``."""
        document = load_toml(path, "sitl config file")  # its errors already name the file
        try:
            return section_from_mapping(cls, document, "sitl")
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc


def gains_from_params(table: ParamTable) -> AttitudeGains:
    """AttitudeGains from the UUV_* parameters (absent ones keep PX4's defaults)."""
    values = {
        f.name: table.value(PX4_NAMES[f.name], float(getattr(AttitudeGains, f.name)))
        for f in fields(AttitudeGains)
    }
    return AttitudeGains(**values)


def make_setpoint(
    quaternion: NDArray[np.float64],
    thrust_body: NDArray[np.float64],
    body_rates: NDArray[np.float64] | None,
) -> AttitudeSetpoint:
    """The simulation's setpoint from the commander's attitude, thrust and rates."""
    return AttitudeSetpoint(quaternion=quaternion, thrust_body=thrust_body, body_rates=body_rates)


@dataclass
class EventCounts:
    """What happened in the simulated world so far (updated by the vehicle thread)."""

    catches: int = 0
    ring_passes: int = 0
    wall_collisions: int = 0
    obstacle_collisions: int = 0

    def add(self, report: StepReport) -> None:
        """Count the events of one simulation step."""
        if report.events:
            passes = report.ring_passes
            self.ring_passes += len(passes)
            self.catches += sum(1 for p in passes if p.caught)
            self.wall_collisions += len(report.wall_collisions)
            self.obstacle_collisions += len(report.obstacle_collisions)


@dataclass
class StandIn:
    """A running (after :meth:`start`) simulated PX4 HippoCampus."""

    simulation: Simulation
    vehicle: MavlinkVehicle
    camera: SimulatedCamera | None
    events: EventCounts = field(default_factory=EventCounts)
    video: VideoStream | None = None

    def start(self) -> None:
        """Start the video stream (if any) and the vehicle thread."""
        if self.video is not None:
            self.video.start()
        self.vehicle.start()

    def stop(self) -> None:
        """Stop the vehicle thread and close every socket (safe to call twice)."""
        try:
            self.vehicle.stop()
        finally:
            if self.camera is not None:
                self.camera.close()
            if self.video is not None:
                self.video.close()

    def __enter__(self) -> StandIn:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def create_stand_in(
    scenario: Scenario | str | Path = "default",
    mavlink_url: str = "udpout://127.0.0.1:14540",
    *,
    detections_url: str | None = None,
    speed: float | None = None,
    param_file: str | Path | None = None,
    config: MavlinkVehicleConfig | None = None,
    camera_params: CameraParams | None = None,
    seed: int = 0,
    video_url: str | None = None,
) -> StandIn:
    """Build (not start) the stand-in; ConfigError/ValueError on bad inputs."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    table = load_param_table(param_file if param_file is not None else DEFAULT_PARAM_FILE)
    base = config or MavlinkVehicleConfig()
    if speed is not None:  # an explicit speed wins over the config's
        base = replace(base, speed=speed)
    simulation = Simulation(
        scenario,
        gains=gains_from_params(table),
        seed=seed,
        control_rate=base.control_rate,
    )

    def apply_params(params: ParamTable) -> None:
        simulation.gains = gains_from_params(params)

    camera = None
    cam_params = camera_params or CameraParams()
    if detections_url is not None:
        destination = parse_detection_url(detections_url)
        camera = SimulatedCamera(
            cam_params,
            destination,
            clock_origin=time.time() - simulation.time,
        )
    video = None
    sensors: list[Any] = [] if camera is None else [camera]
    if video_url is not None:
        video = _video_stream(scenario, video_url, cam_params, base.speed, seed)
        sensors.append(RenderedCamera(cam_params, video))
    tank = simulation.world.tank

    def inside_tank(position: NDArray[np.float64]) -> bool:
        return tank.contains((float(position[0]), float(position[1]), float(position[2])))

    events = EventCounts()
    try:
        vehicle = MavlinkVehicle(
            simulation,
            table,
            make_setpoint,
            mavlink_url,
            base,
            sensors=tuple(sensors),
            on_params_changed=apply_params,
            inside_tank=inside_tank,
            on_step=events.add,
        )
    except BaseException:
        if camera is not None:
            camera.close()
        raise
    if video is not None:
        video.vehicle_clock = vehicle.monotonic_at
    return StandIn(simulation, vehicle, camera, events, video)


def _video_stream(
    scenario: Scenario, url: str, camera: CameraParams, speed: float, seed: int
) -> VideoStream:
    """The rendered frames of the stand-in's camera as a stream at ``url`` (not started)."""
    from companion.vision.camera_model import load_camera_info, simulated_camera_file
    from companion.vision.markers import load_layout
    from sitl.sensors.rendering import RingRenderer

    address = parse_video_url(url)
    ring = scenario.ring
    inner, outer = (ring.inner_radius, ring.outer_radius) if ring is not None else (0.2, 0.25)
    renderer = RingRenderer(load_camera_info(simulated_camera_file()), load_layout(), inner, outer)
    return VideoStream(renderer, address, camera.rate, camera.latency, speed, seed)


def format_status(stand_in: StandIn) -> str:
    """One status line: time, real-time factor, arming, mode, position, nose direction,
    catches/ring passes, collisions (walls + obstacles) and traffic."""
    s = stand_in.vehicle.status()
    w, x, y, z = s.quaternion
    # the nose direction is enough to see what the vehicle does (no Euler angles)
    nose = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    det = ""
    if stand_in.camera is not None:
        det = f" det={stand_in.camera.counters.sent}"
    if stand_in.video is not None:
        video = stand_in.video.counters
        det += f" video={video.sent}/{video.rendered} late={video.late}"
    return (
        f"t={s.time:7.2f}s rtf={s.realtime_factor:4.2f} "
        f"{'ARMED   ' if s.armed else 'disarmed'} {s.mode:<11} "
        f"pos=({s.position[0]:5.2f},{s.position[1]:5.2f},{s.position[2]:5.2f}) "
        f"nose=({nose[0]:+.2f},{nose[1]:+.2f},{nose[2]:+.2f}) "
        f"caught={stand_in.events.catches}/{stand_in.events.ring_passes} "
        f"hits={stand_in.events.wall_collisions + stand_in.events.obstacle_collisions} "
        f"rx={s.counters.received} "
        f"bad={s.counters.malformed} peers={s.peers}{det}"
    )


def serve(
    stand_in: StandIn,
    stop: threading.Event,
    *,
    duration: float | None = None,
    out: TextIO | None = sys.stdout,
) -> None:
    """Run ``stand_in`` until ``stop`` is set, ``duration`` [s, wall] elapses or it fails."""
    start = time.monotonic()
    try:
        stand_in.start()
        next_line = start
        while not stop.is_set():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if not stand_in.vehicle.running:
                break  # the loop failed; stop() below re-raises the reason
            if out is not None and now >= next_line:
                print(format_status(stand_in), file=out, flush=True)
                next_line += 1.0
            wait = next_line - now if out is not None else 0.2
            if duration is not None:
                wait = min(wait, start + duration - now)
            stop.wait(max(0.0, min(wait, 0.2)))
    finally:
        stand_in.stop()


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hippo sitl`` (arguments from ``companion.tools.cli``)."""
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise ConfigError(f"--speed must be > 0, got {args.speed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be > 0, got {args.duration}")
    config = SitlConfig.from_toml(args.config) if args.config else SitlConfig()
    detections = None if args.detections in (None, "off") else args.detections
    stand_in = create_stand_in(
        args.scenario,
        args.mavlink,
        detections_url=detections,
        speed=args.speed,
        param_file=args.params,
        config=config.mavlink,
        camera_params=config.camera,
        video_url=getattr(args, "video", None),
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous: dict[signal.Signals, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    out = None if getattr(args, "verbosity", 0) < 0 else sys.stdout
    try:
        if out is not None:
            scenario = stand_in.simulation.scenario
            video = f", video {args.video}" if getattr(args, "video", None) else ""
            print(
                f"hippo sitl: scenario {scenario.name!r}, MAVLink {args.mavlink}, "
                f"detections {detections or 'off'}{video}, "
                f"speed {stand_in.vehicle.config.speed:g}; Ctrl-C stops",
                file=out,
                flush=True,
            )
        serve(stand_in, stop, duration=args.duration, out=out)
    except RuntimeError as exc:
        print(f"hippo sitl: {exc}", file=sys.stderr)
        return 1
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if out is not None:
        # the final counts (catches/passes, contacts): ground truth for whoever ran us
        print(f"hippo sitl: stopped; {format_status(stand_in)}", file=out, flush=True)
    return 0
