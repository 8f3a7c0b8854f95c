"""The SITL stand-in's simulation loop: vehicle physics, thrusters, PX4-like attitude control
and the world, stepped as fast as the machine allows (no wall clock here).

One physics step (default 1 ms) is: [attitude controller + allocation at ``control_rate``,
held in between; a new setpoint object passed to :meth:`Simulation.step` takes effect at
once] → RK4 of the 17-element state (rigid body 13 + motor speeds 4, motor lag included) →
quaternion renormalisation → wall/obstacle contacts → catch test. Given the
scenario, parameters and ``seed``, a run is deterministic (the seed only matters when the
scenario has a random disturbance).

:meth:`Simulation.step` advances by ``dt`` (rounded to whole physics steps) holding one
attitude setpoint, as PX4 holds the last offboard setpoint. ``None`` is the neutral command —
zero torque and thrust, motors commanded to stop: what a disarmed or failsafe vehicle does.
The attitude controller then does not run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model import rotations
from companion.model.vehicle import HIPPO3, VehicleParams
from sitl.px4.attitude_control import AttitudeGains, attitude_control_scalar, load_gains
from sitl.simulation.scenario import Scenario, load_scenario
from sitl.vehicle.dynamics import (
    BODY_STATE_SIZE,
    HydroModel,
    VehicleState,
    body_derivative,
    body_vector,
    renormalize_quaternion,
    rk4_step,
    state_from_vector,
)
from sitl.vehicle.thrusters import ThrusterSet
from sitl.vehicle.world import Event, ObstacleCollision, RingPass, WallCollision, World

FloatArray = NDArray[np.float64]

DEFAULT_CONTROL_RATE = 250.0
"""PX4's uuv_att_control publishes its actuator commands at 250 Hz [Hz]."""


def _array(name: str, value: ArrayLike, size: int) -> FloatArray:
    a = np.array(value, dtype=np.float64).reshape(-1)
    if a.shape != (size,):
        raise ValueError(f"setpoint.{name} must have {size} elements, got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"setpoint.{name} must be finite, got {a!r}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What an offboard SET_ATTITUDE_TARGET gives PX4's attitude controller."""

    quaternion: np.ndarray
    """(4,) desired attitude w, x, y, z (body FRD → world NED); normalised on creation."""
    thrust_body: np.ndarray
    """(3,) normalised thrust in [-1, 1] along body FRD axes; HippoCampus uses x only."""
    body_rates: np.ndarray | None = None
    """(3,) optional body rate feed-forward [rad/s] FRD."""
    _q: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _thrust: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _rates: tuple[float, ...] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        q = _array("quaternion", self.quaternion, 4)
        norm = float(np.linalg.norm(q))
        if norm < 1e-9:
            raise ValueError("setpoint.quaternion must be non-zero")
        q = q / norm
        q.setflags(write=False)
        object.__setattr__(self, "quaternion", q)
        object.__setattr__(self, "thrust_body", _array("thrust_body", self.thrust_body, 3))
        if self.body_rates is not None:
            object.__setattr__(self, "body_rates", _array("body_rates", self.body_rates, 3))
        # float copies for the simulator's control loop
        object.__setattr__(self, "_q", tuple(q.tolist()))
        object.__setattr__(self, "_thrust", tuple(self.thrust_body.tolist()))
        rates = None if self.body_rates is None else tuple(self.body_rates.tolist())
        object.__setattr__(self, "_rates", rates)

    @classmethod
    def hold(cls, quaternion: ArrayLike, thrust: float = 0.0) -> AttitudeSetpoint:
        """Attitude ``quaternion`` with forward thrust ``thrust`` (normalised)."""
        return cls(np.asarray(quaternion, dtype=np.float64), np.array([thrust, 0.0, 0.0]))


@dataclass(frozen=True)
class StepReport:
    """What happened during one :meth:`Simulation.step`."""

    time_start: float
    """[s] simulation time before the step."""
    time_end: float
    """[s] simulation time after the step."""
    physics_steps: int
    """Number of physics steps taken."""
    events: tuple[Event, ...] = ()
    """Contacts and ring passes in time order."""
    torque_command: FloatArray = field(default_factory=lambda: np.zeros(3))
    """(3,) last normalised torque command of the attitude controller."""
    thrust_command: FloatArray = field(default_factory=lambda: np.zeros(3))
    """(3,) last normalised thrust command."""
    motor_commands: FloatArray = field(default_factory=lambda: np.zeros(4))
    """(4,) last normalised motor commands in [-1, 1] (PX4 actuator outputs)."""

    @property
    def caught(self) -> bool:
        """Whether the ring was caught during the step."""
        return any(isinstance(e, RingPass) and e.caught for e in self.events)

    @property
    def ring_passes(self) -> tuple[RingPass, ...]:
        """Every crossing of the ring plane by the nose tip."""
        return tuple(e for e in self.events if isinstance(e, RingPass))

    @property
    def wall_collisions(self) -> tuple[WallCollision, ...]:
        """Contacts with tank walls that began during the step."""
        return tuple(e for e in self.events if isinstance(e, WallCollision))

    @property
    def obstacle_collisions(self) -> tuple[ObstacleCollision, ...]:
        """Contacts with obstacles that began during the step."""
        return tuple(e for e in self.events if isinstance(e, ObstacleCollision))

    @property
    def collided(self) -> bool:
        """Whether any wall or obstacle contact began during the step."""
        return any(isinstance(e, WallCollision | ObstacleCollision) for e in self.events)


class Simulation:
    """The vehicle in its world, stepped in simulated time (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        vehicle: VehicleParams = HIPPO3,
        gains: AttitudeGains | None = None,
        physics_dt: float = 0.001,
        seed: int = 0,
        control_rate: float = DEFAULT_CONTROL_RATE,
    ) -> None:
        if not (math.isfinite(physics_dt) and physics_dt > 0):
            raise ValueError(f"physics_dt must be finite and > 0, got {physics_dt!r}")
        if not (math.isfinite(control_rate) and control_rate > 0):
            raise ValueError(f"control_rate must be finite and > 0, got {control_rate!r}")
        self.scenario = scenario if scenario is not None else load_scenario("default")
        self.vehicle = vehicle
        self.gains = gains if gains is not None else load_gains()
        """PX4 attitude gains (default: ``px4_params/hippocampus.params``); may be replaced at
        any time (e.g. after a PARAM_SET), effective at the next controller update."""
        self.physics_dt = float(physics_dt)
        self.control_interval = max(1, round(1.0 / (control_rate * self.physics_dt)))
        """Physics steps per controller update."""
        self.model = HydroModel.from_vehicle(vehicle)
        self.thrusters = ThrusterSet.from_vehicle(vehicle)
        self.world = World(
            self.scenario.environment, self.scenario.ring, self.scenario.catch, vehicle=vehicle
        )
        self._seed = seed
        self.reset(seed=seed)

    # ---- state ----
    def reset(self, state: VehicleState | None = None, *, seed: int | None = None) -> None:
        """Start again from the scenario's initial state at t = 0, or from ``state``.

        ``seed`` re-seeds the disturbance (default: the seed given at construction).
        """
        if state is None:
            s = self.scenario.start
            state = VehicleState(
                time=0.0,
                position=np.array(s.position),
                velocity=np.array(s.velocity),
                quaternion=np.array(s.quaternion),
                angular_velocity=np.array(s.angular_velocity),
                motor_speeds=np.zeros(self.thrusters.count),
            )
        if state.motor_speeds.shape != (self.thrusters.count,):
            raise ValueError(
                f"state.motor_speeds must have {self.thrusters.count} elements, "
                f"got {state.motor_speeds.shape}"
            )
        self._x: list[float] = body_vector(state) + state.motor_speeds.tolist()
        self._t0 = state.time
        self._steps = 0
        self._speed_cmd = [0.0] * self.thrusters.count
        self._setpoint: AttitudeSetpoint | None = None
        self._since_update = self.control_interval  # the first physics step updates
        self._torque_cmd = np.zeros(3)
        self._thrust_cmd = np.zeros(3)
        self._motor_cmd = np.zeros(self.thrusters.count)
        self._rng = np.random.default_rng(self._seed if seed is None else seed)
        self._disturbance = [0.0] * 6
        self.world.reset()
        self.catches = 0
        """Number of catches since the last reset."""

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return self._t0 + self._steps * self.physics_dt

    @property
    def state(self) -> VehicleState:
        """A copy of the current state."""
        return state_from_vector(self._x, self.time, self._x[BODY_STATE_SIZE:])

    @property
    def disturbance_wrench(self) -> FloatArray:
        """(6,) current random body wrench (force [N], moment [N m]); zero when disabled."""
        return np.array(self._disturbance)

    # ---- stepping ----
    def step(self, setpoint: AttitudeSetpoint | None, dt: float) -> StepReport:
        """Advance by ``dt`` [s] (rounded to whole physics steps) holding ``setpoint``.

        ``None`` = neutral (zero torque and thrust: the disarmed / failsafe vehicle). The
        report carries the wall/obstacle contacts that began and the ring passes.
        """
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        n_steps = round(dt / self.physics_dt)
        t_start = self.time
        events: list[Event] = []
        h = self.physics_dt
        model = self.model
        thr = self.thrusters
        wrench_of = thr.wrench_from_speeds_scalar
        tau = thr.time_constant
        inv_tau = 1.0 / tau if tau > 0 else 0.0
        nb = BODY_STATE_SIZE
        dist = self._disturbance
        dist_on = self.scenario.disturbance.active
        cmd = self._speed_cmd
        world = self.world
        has_ring = world.ring_params is not None

        def f(y: list[float]) -> list[float]:
            n = y[nb:]
            wr = wrench_of(n)
            if dist_on:
                wr = [a + b for a, b in zip(wr, dist)]
            d = body_derivative(model, y, wr)
            if inv_tau:
                d.extend([(c - ni) * inv_tau for c, ni in zip(cmd, n)])
            else:
                d.extend([0.0] * len(n))
            return d

        x = self._x
        if setpoint is not self._setpoint:  # a new setpoint takes effect at once
            self._setpoint = setpoint
            self._since_update = self.control_interval
        for _ in range(n_steps):
            if self._since_update >= self.control_interval:
                self._since_update = 0
                self._update_commands(x, setpoint)
                cmd[:] = self._speed_cmd
                if not inv_tau:
                    x[nb:] = cmd
            if dist_on:
                self._update_disturbance(h)
            t0 = self._t0 + self._steps * h
            tip0 = world.tip(x) if has_ring else None
            x = rk4_step(f, x, h)
            renormalize_quaternion(x)
            self._steps += 1
            self._since_update += 1
            t1 = self._t0 + self._steps * h
            contacts = world.resolve_contacts(x, t1)
            if contacts:
                events.extend(contacts)
            if tip0 is not None:
                rim = world.rim_contact(x, t1)
                if rim is not None:
                    events.append(rim)
                ring_pass = world.ring_pass(tip0, world.tip(x), t0, t1)
                if ring_pass is not None:
                    events.append(ring_pass)
                    if ring_pass.caught:
                        self.catches += 1
        self._x = x
        return StepReport(
            time_start=t_start,
            time_end=self.time,
            physics_steps=n_steps,
            events=tuple(events),
            torque_command=self._torque_cmd.copy(),
            thrust_command=self._thrust_cmd.copy(),
            motor_commands=self._motor_cmd.copy(),
        )

    def run(self, setpoint: AttitudeSetpoint | None, duration: float) -> StepReport:
        """Alias of :meth:`step` for long open-loop runs."""
        return self.step(setpoint, duration)

    def _update_commands(self, x: Sequence[float], setpoint: AttitudeSetpoint | None) -> None:
        """Attitude controller + allocation from the current state (or neutral)."""
        if setpoint is None:
            self._torque_cmd = np.zeros(3)
            self._thrust_cmd = np.zeros(3)
            u = np.zeros(self.thrusters.count)
        else:
            torque, thrust = attitude_control_scalar(
                x[3:7], x[10:13], setpoint._q, setpoint._thrust, self.gains, setpoint._rates
            )
            self._torque_cmd = np.array(torque)
            self._thrust_cmd = np.array(thrust)
            u = np.array(self.thrusters.allocate_scalar(torque, thrust))
        self._motor_cmd = u
        n_max = self.thrusters.curve.max_motor_speed
        self._speed_cmd = [n_max * c for c in u.tolist()]

    def _update_disturbance(self, h: float) -> None:
        d = self.scenario.disturbance
        a = math.exp(-h / d.correlation_time)
        k = math.sqrt(1.0 - a * a)
        xi = self._rng.standard_normal(6)
        for i in range(6):
            std = d.force_std if i < 3 else d.torque_std
            self._disturbance[i] = a * self._disturbance[i] + k * std * float(xi[i])


def upright_setpoint(yaw: float = 0.0, thrust: float = 0.0) -> AttitudeSetpoint:
    """Level attitude with heading ``yaw`` [rad] (from north towards east) and forward thrust."""
    q = rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    return AttitudeSetpoint.hold(q, thrust)
