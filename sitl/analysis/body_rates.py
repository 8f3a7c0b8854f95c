"""Thesis 4.1 — body-rate response: how fast does the vehicle turn under PX4's attitude control?

Step responses of the 6-DOF hippo3 model with PX4's ``uuv_att_control`` law (gains from
``px4_params/hippocampus.params``) in open water (no walls): pitch and yaw steps of several
amplitudes, without and with forward thrust. Reported per step: the time to 1/e of the initial
attitude error ("time constant"), the time to 10 %, the residual after the run and the peak
body rate — the figures that justify the planner's body-rate limit ω_max and the thesis'
assumption that body rates build up slowly compared with a quadrocopter's. Roll is not
analysed: it is irrelevant for the rotationally symmetric hull.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.model import rotations
from companion.model.environment import Environment, Tank
from sitl.analysis.report import Report, progress_for
from sitl.simulation.scenario import InitialState, Scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StepResponse:
    """Attitude error and body rates over time after an attitude setpoint step."""

    time: FloatArray  # (K,) [s]
    error: FloatArray  # (K,) angle to the setpoint [rad]
    body_rates: FloatArray  # (K, 3) [rad/s] FRD

    def time_to_fraction(self, fraction: float) -> float:
        """First time [s] the error is at most ``fraction`` of the initial error (NaN if never)."""
        reached = np.flatnonzero(self.error <= fraction * self.error[0])
        return float(self.time[reached[0]]) if reached.size else float("nan")

    @property
    def time_constant(self) -> float:
        """Time to 1/e of the initial error [s]."""
        return self.time_to_fraction(math.exp(-1.0))

    @property
    def peak_rate(self) -> float:
        """Largest ‖ω‖ during the response [rad/s]."""
        return float(np.max(np.linalg.norm(self.body_rates, axis=1)))


def open_water() -> Scenario:
    """A scenario without walls in reach (the vehicle at 100 m depth in a 200 m box)."""
    return Scenario(
        name="open water",
        environment=Environment(
            tank=Tank(lower=(-100.0, -100.0, 0.0), upper=(100.0, 100.0, 200.0))
        ),
        start=InitialState(position=(0.0, 0.0, 100.0)),
    )


def step_response(
    setpoint: FloatArray, thrust: float, duration: float = 4.0, dt: float = 0.005
) -> StepResponse:
    """Hold the attitude ``setpoint`` (4,) with normalised forward ``thrust`` from rest, level."""
    sim = Simulation(open_water())
    sp = AttitudeSetpoint(np.asarray(setpoint, dtype=np.float64), np.array([thrust, 0.0, 0.0]))
    times, errors, rates = (
        [0.0],
        [float(rotations.angle_between(sim.state.quaternion, sp.quaternion))],
        [np.zeros(3)],
    )
    while sim.time < duration - 1e-9:
        sim.step(sp, dt)
        state = sim.state
        times.append(sim.time)
        errors.append(float(rotations.angle_between(state.quaternion, sp.quaternion)))
        rates.append(np.array(state.angular_velocity))
    return StepResponse(np.array(times), np.array(errors), np.array(rates))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=4.0, help="length of each step [s]")


def _cases(quick: bool) -> list[tuple[str, str, float, float]]:
    pitch = [30.0, 90.0] if quick else [30.0, 60.0, 90.0]
    yaw = [90.0] if quick else [45.0, 90.0, 170.0]
    thrusts = [0.0, 0.3]
    cases = [("pitch", f"{a:g}", a, t) for a in pitch for t in thrusts]
    cases += [("yaw", f"{a:g}", a, t) for a in yaw for t in thrusts]
    return cases


def run(args: argparse.Namespace) -> Report:
    """Step responses for each case; one table row and one curve per case."""
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError("--duration must be > 0")
    rows: list[dict[str, Any]] = []
    curves: list[tuple[str, StepResponse]] = []
    cases = _cases(args.quick)
    progress = progress_for("body-rates", len(cases), args)
    for axis, label, degrees, thrust in cases:
        unit = np.array([0.0, 1.0, 0.0]) if axis == "pitch" else np.array([0.0, 0.0, 1.0])
        sign = -1.0 if axis == "pitch" else 1.0  # pitch steps nose down (a dive)
        q = rotations.from_axis_angle(unit, sign * math.radians(degrees))
        response = step_response(q, thrust, args.duration)
        rows.append(
            {
                "axis": axis,
                "step_deg": degrees,
                "thrust": thrust,
                "time_constant_s": response.time_constant,
                "time_to_10pct_s": response.time_to_fraction(0.1),
                "residual_deg": math.degrees(float(response.error[-1])),
                "peak_rate_rad_s": response.peak_rate,
            }
        )
        curves.append((f"{axis} {label}° thrust {thrust:g}", response))
        progress.case(
            f"{axis} {label}°, thrust {thrust:g}", f"time constant {response.time_constant:.2f} s"
        )

    def draw(fig: Any) -> None:
        ax1 = fig.add_subplot(1, 2, 1)
        ax2 = fig.add_subplot(1, 2, 2)
        for name, r in curves:
            ax1.plot(r.time, np.degrees(r.error), label=name)
            ax2.plot(r.time, np.linalg.norm(r.body_rates, axis=1), label=name)
        ax1.set(xlabel="time [s]", ylabel="attitude error [deg]", title="attitude error")
        ax2.set(xlabel="time [s]", ylabel="‖ω‖ [rad/s]", title="body rate")
        ax1.legend(fontsize=7)
        ax1.grid(True)
        ax2.grid(True)

    peak = max(r["peak_rate_rad_s"] for r in rows)
    return Report(
        title="Body-rate response (PX4 uuv_att_control on hippo3)",
        rows=rows,
        summary={"peak_rate_rad_s": peak, "cases": len(rows)},
        figure=draw,
    )
