"""6-DOF rigid-body and hydrodynamic model of the vehicle (Fossen), integrated with RK4.

Equations of motion in the body frame FRD about the centre of gravity (CoG at the origin, so
``M_RB = diag(m, m, m, Jx, Jy, Jz)``; added mass diagonal, ``M_A = diag(X_u̇, …, N_ṙ)``, all
positive magnitudes as in :class:`~companion.model.vehicle.VehicleParams`):

    (M_RB + M_A) ν̇ + C_RB(ν) ν + C_A(ν) ν + D(ν) ν + g(η) = τ

with ν = (v, ω) body velocity [m/s] and rate [rad/s]. For diagonal masses the Coriolis terms are

    C_RB ν + C_A ν = ( ω × (M₁₁ v) ,  ω × (M₂₂ ω) + v × (M₁₁ v) )

where ``M₁₁ = m + diag(X_u̇, Y_v̇, Z_ẇ)`` and ``M₂₂ = J + diag(K_ṗ, M_q̇, N_ṙ)`` (the last term is
the Munk moment of the added mass; ``v × m v = 0``, so using M₁₁ there is exact). Damping is
``D(ν) ν = (d_lin + d_quad |ν|) ∘ ν`` per axis. Restoring force/moment from weight ``W = m g`` at
the CoG and buoyancy ``B = k W`` (k = ``buoyancy_compensation``) at the centre of buoyancy
``r_b``: with ``e = Rᵀ e_z`` (world down in body axes), ``f = (W − B) e``, ``m = r_b × (−B e)``.

Kinematics (world NED): ``ṗ = R(q) v``, ``q̇ = ½ q ⊗ (0, ω)``. Attitude is a unit quaternion
(w, x, y, z) body → world; it is renormalised after every RK4 step.

The model conserves ``E = ½ vᵀM₁₁v + ½ ωᵀM₂₂ω + (B − W) p_z + B (R r_b)_z`` without damping and
thrust, and the world-frame impulses ``R M₁₁ v`` and ``R M₂₂ ω + p × R M₁₁ v`` additionally
without restoring forces (Kirchhoff's equations); the tests check both.

Hot path: :func:`body_derivative` works on plain Python floats (a 13-element list) because for
one vehicle this is several times faster than numpy on 3-vectors; the numpy functions here
(energy, impulse, conversions) are for analysis and tests.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.model import rotations
from companion.model.vehicle import VehicleParams

FloatArray = NDArray[np.float64]

# layout of the 13-element rigid-body vector
POS = slice(0, 3)  # NED position [m]
QUAT = slice(3, 7)  # w, x, y, z
VEL = slice(7, 10)  # body FRD velocity [m/s]
RATE = slice(10, 13)  # body FRD angular velocity [rad/s]
BODY_STATE_SIZE = 13


@dataclass
class VehicleState:
    """Full simulator state at ``time`` (world NED / body FRD, SI units)."""

    time: float
    """Simulation time [s]."""
    position: FloatArray
    """(3,) CoG position in NED [m]."""
    velocity: FloatArray
    """(3,) CoG velocity in NED, world frame [m/s]."""
    quaternion: FloatArray
    """(4,) attitude w, x, y, z, body FRD → world NED (unit)."""
    angular_velocity: FloatArray
    """(3,) body rates p, q, r in FRD [rad/s]."""
    motor_speeds: FloatArray = field(default_factory=lambda: np.zeros(4))
    """(4,) motor speeds [rev/s], signed (negative = reverse)."""

    def __post_init__(self) -> None:
        self.position = _vec("position", self.position, 3)
        self.velocity = _vec("velocity", self.velocity, 3)
        self.quaternion = rotations.normalize(_vec("quaternion", self.quaternion, 4))
        self.angular_velocity = _vec("angular_velocity", self.angular_velocity, 3)
        self.motor_speeds = _vec("motor_speeds", self.motor_speeds, None)
        if not np.isfinite(self.time):
            raise ValueError(f"state.time must be finite, got {self.time!r}")
        self.time = float(self.time)

    @classmethod
    def at_rest(
        cls,
        position: ArrayLike = (0.0, 0.0, 0.0),
        quaternion: ArrayLike = (1.0, 0.0, 0.0, 0.0),
        *,
        time: float = 0.0,
        motor_count: int = 4,
    ) -> VehicleState:
        """A vehicle at ``position`` [m, NED] with attitude ``quaternion``, not moving."""
        return cls(
            time=time,
            position=np.asarray(position, dtype=np.float64),
            velocity=np.zeros(3),
            quaternion=np.asarray(quaternion, dtype=np.float64),
            angular_velocity=np.zeros(3),
            motor_speeds=np.zeros(motor_count),
        )

    def copy(self) -> VehicleState:
        """A deep copy (arrays copied)."""
        return VehicleState(
            self.time,
            self.position.copy(),
            self.velocity.copy(),
            self.quaternion.copy(),
            self.angular_velocity.copy(),
            self.motor_speeds.copy(),
        )

    @property
    def rotation(self) -> FloatArray:
        """R body → world. (3, 3)."""
        return rotations.to_rotation_matrix(self.quaternion)

    @property
    def body_velocity(self) -> FloatArray:
        """Velocity in body FRD [m/s]. (3,)."""
        return self.rotation.T @ self.velocity

    def tip_position(self, tip_length: float) -> FloatArray:
        """NED position of the nose tip ``tip_length`` [m] ahead of the CoG along +x_B. (3,)."""
        return self.position + tip_length * self.rotation[:, 0]


def _vec(name: str, value: ArrayLike, size: int | None) -> FloatArray:
    a = np.array(value, dtype=np.float64).reshape(-1)
    if size is not None and a.shape != (size,):
        raise ValueError(f"state.{name} must have {size} elements, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"state.{name} must be finite, got {a!r}")
    return a


@dataclass(frozen=True)
class HydroModel:
    """Constant coefficients of the 6-DOF model (body FRD, about the CoG; SI units)."""

    mass: float
    """Rigid-body mass m [kg]."""
    inertia: tuple[float, float, float]
    """Rigid-body inertia (Jx, Jy, Jz) [kg m²]."""
    translational_mass: tuple[float, float, float]
    """Diagonal of M₁₁ = m + added mass [kg]."""
    rotational_inertia: tuple[float, float, float]
    """Diagonal of M₂₂ = J + added inertia [kg m²]."""
    linear_damping: tuple[float, float, float, float, float, float]
    """(X_u, Y_v, Z_w, K_p, M_q, N_r) [N s/m, N m s]."""
    quadratic_damping: tuple[float, float, float, float, float, float]
    """Quadratic damping, same order [N s²/m², N m s²]."""
    weight: float
    """W = m g [N]."""
    buoyancy: float
    """B [N] (0 together with weight 0 switches restoring forces off)."""
    center_of_buoyancy: tuple[float, float, float]
    """r_b in body FRD [m]."""

    @classmethod
    def from_vehicle(
        cls, vehicle: VehicleParams, *, damping: bool = True, restoring: bool = True
    ) -> HydroModel:
        """The model of ``vehicle``; ``damping``/``restoring`` False switch those terms off."""
        m = vehicle.mass
        lin = (*vehicle.linear_damping, *vehicle.angular_damping)
        quad = (*vehicle.quadratic_damping, *vehicle.angular_quadratic_damping)
        zero6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        w = m * vehicle.gravity
        a = vehicle.added_mass
        ai = vehicle.added_inertia
        j = vehicle.inertia
        return cls(
            mass=m,
            inertia=j,
            translational_mass=(m + a[0], m + a[1], m + a[2]),
            rotational_inertia=(j[0] + ai[0], j[1] + ai[1], j[2] + ai[2]),
            linear_damping=lin if damping else zero6,
            quadratic_damping=quad if damping else zero6,
            weight=w if restoring else 0.0,
            buoyancy=w * vehicle.buoyancy_compensation if restoring else 0.0,
            center_of_buoyancy=vehicle.center_of_buoyancy if restoring else (0.0, 0.0, 0.0),
        )

    @property
    def surge_time_constant(self) -> float:
        """(m + X_u̇) / X_u: e-folding time of a coasting surge velocity [s]."""
        return self.translational_mass[0] / self.linear_damping[0]


def body_derivative(model: HydroModel, x: Sequence[float], wrench: Sequence[float]) -> list[float]:
    """Time derivative of the 13-element rigid-body vector under a body ``wrench``.

    ``x`` = (p NED [m], q w,x,y,z, v body [m/s], ω body [rad/s]); ``wrench`` = (force FRD [N],
    moment FRD [N m]) of thrusters and disturbances (restoring, Coriolis and damping terms
    are added here). Returns the 13 derivatives as a list of floats.
    """
    qw, qx, qy, qz, u, v, w, p, q, r = x[3:13]
    fx, fy, fz, mx, my, mz = wrench
    # rotation matrix body -> world
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

    m1, m2, m3 = model.translational_mass
    j1, j2, j3 = model.rotational_inertia
    d = model.linear_damping
    dq = model.quadratic_damping

    # restoring: e = R^T e_z (world down in body axes)
    bw = model.weight - model.buoyancy
    b = model.buoyancy
    rbx, rby, rbz = model.center_of_buoyancy
    fx += bw * r20 - (d[0] + dq[0] * abs(u)) * u
    fy += bw * r21 - (d[1] + dq[1] * abs(v)) * v
    fz += bw * r22 - (d[2] + dq[2] * abs(w)) * w
    # r_b x (-B e)
    mx += -b * (rby * r22 - rbz * r21) - (d[3] + dq[3] * abs(p)) * p
    my += -b * (rbz * r20 - rbx * r22) - (d[4] + dq[4] * abs(q)) * q
    mz += -b * (rbx * r21 - rby * r20) - (d[5] + dq[5] * abs(r)) * r

    # Coriolis / centripetal: P = M11 v, L = M22 ω
    px_, py_, pz_ = m1 * u, m2 * v, m3 * w
    lx, ly, lz = j1 * p, j2 * q, j3 * r
    # force: - ω × P
    fx -= q * pz_ - r * py_
    fy -= r * px_ - p * pz_
    fz -= p * py_ - q * px_
    # moment: - ω × L - v × P
    mx -= (q * lz - r * ly) + (v * pz_ - w * py_)
    my -= (r * lx - p * lz) + (w * px_ - u * pz_)
    mz -= (p * ly - q * lx) + (u * py_ - v * px_)

    return [
        r00 * u + r01 * v + r02 * w,
        r10 * u + r11 * v + r12 * w,
        r20 * u + r21 * v + r22 * w,
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q - qx * r + qz * p),
        0.5 * (qw * r + qx * q - qy * p),
        fx / m1,
        fy / m2,
        fz / m3,
        mx / j1,
        my / j2,
        mz / j3,
    ]


Derivative = Callable[[list[float]], list[float]]


def rk4_step(f: Derivative, x: list[float], h: float) -> list[float]:
    """One classical Runge-Kutta step of size ``h`` [s] for ``ẋ = f(x)`` (lists of floats)."""
    k1 = f(x)
    k2 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k1)])
    k3 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k2)])
    k4 = f([xi + h * ki for xi, ki in zip(x, k3)])
    h6 = h / 6.0
    return [xi + h6 * (a + 2.0 * (b + c) + e) for xi, a, b, c, e in zip(x, k1, k2, k3, k4)]


def renormalize_quaternion(x: list[float]) -> None:
    """Scale the quaternion entries 3..6 of ``x`` back to unit length (in place)."""
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    inv = 1.0 / (qw * qw + qx * qx + qy * qy + qz * qz) ** 0.5
    x[3], x[4], x[5], x[6] = qw * inv, qx * inv, qy * inv, qz * inv


def body_vector(state: VehicleState) -> list[float]:
    """The 13-element rigid-body vector of ``state`` (velocity turned into body FRD)."""
    v_body = state.rotation.T @ state.velocity
    return [
        *state.position.tolist(),
        *state.quaternion.tolist(),
        *v_body.tolist(),
        *state.angular_velocity.tolist(),
    ]


def state_from_vector(
    x: Sequence[float], time: float, motor_speeds: Sequence[float] | FloatArray
) -> VehicleState:
    """Inverse of :func:`body_vector` (body velocity turned back into world NED)."""
    a = np.asarray(x[:BODY_STATE_SIZE], dtype=np.float64)
    q = a[QUAT]
    return VehicleState(
        time=time,
        position=a[POS].copy(),
        velocity=rotations.to_rotation_matrix(q) @ a[VEL],
        quaternion=q.copy(),
        angular_velocity=a[RATE].copy(),
        motor_speeds=np.array(motor_speeds, dtype=np.float64),
    )


class RigidBody:
    """Integrates the rigid body alone under a wrench held constant over each step."""

    def __init__(self, model: HydroModel) -> None:
        self.model = model

    def step(self, x: list[float], wrench: Sequence[float], h: float) -> list[float]:
        """One RK4 step of ``h`` [s] with a constant body ``wrench``; quaternion renormalised."""
        model = self.model

        def f(y: list[float]) -> list[float]:
            return body_derivative(model, y, wrench)

        out = rk4_step(f, x, h)
        renormalize_quaternion(out)
        return out

    def simulate(
        self, state: VehicleState, wrench: Sequence[float], duration: float, h: float = 0.001
    ) -> VehicleState:
        """``state`` advanced by ``duration`` [s] (whole steps of ``h``) under a constant wrench."""
        steps = round(duration / h)
        x = body_vector(state)
        for _ in range(steps):
            x = self.step(x, wrench, h)
        return state_from_vector(x, state.time + steps * h, state.motor_speeds)


# ---- conserved quantities (analysis and tests) ----
def kinetic_energy(model: HydroModel, state: VehicleState) -> float:
    """½ vᵀ M₁₁ v + ½ ωᵀ M₂₂ ω including added mass [J]."""
    v = state.body_velocity
    w = state.angular_velocity
    return 0.5 * float(
        np.dot(np.asarray(model.translational_mass) * v, v)
        + np.dot(np.asarray(model.rotational_inertia) * w, w)
    )


def potential_energy(model: HydroModel, state: VehicleState) -> float:
    """(B − W) p_z + B (R r_b)_z [J] (NED: z down), zero at the surface for neutral buoyancy."""
    r_b_world = state.rotation @ np.asarray(model.center_of_buoyancy)
    return float(
        (model.buoyancy - model.weight) * state.position[2] + model.buoyancy * r_b_world[2]
    )


def world_impulse(model: HydroModel, state: VehicleState) -> tuple[FloatArray, FloatArray]:
    """World-frame linear impulse R M₁₁ v and angular impulse about the NED origin. (3,), (3,)."""
    r = state.rotation
    lin = r @ (np.asarray(model.translational_mass) * state.body_velocity)
    ang = r @ (np.asarray(model.rotational_inertia) * state.angular_velocity)
    return lin, ang + np.cross(state.position, lin)
