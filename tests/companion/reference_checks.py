"""Slow, independent reference evaluations for the feasibility and collision tests.

Per candidate (a Python loop: this is test code) with numpy.polynomial: dense sampling of
≥ 2,000 points plus the analytic extrema (real roots of the derivative inside [0, T]). The
code under test never uses these.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import Polynomial

from companion.model.environment import CylinderObstacle, SphereObstacle
from companion.planning.primitive import Primitive

SAMPLES = 2001


def axis_polynomials(primitive: Primitive, i: int) -> list[Polynomial]:
    """Position polynomials p_k(t) of candidate i, k = 0..2."""
    coeffs = primitive.coefficients(0)
    return [Polynomial([float(c[i, k]) for c in coeffs]) for k in range(3)]


def critical_times(poly: Polynomial, T: float) -> np.ndarray:
    """Real roots of poly' in [0, T], plus 0 and T."""
    d = poly.deriv()
    times = [0.0, T]
    if d.degree() > 0 and np.any(d.coef != 0):
        r = d.roots()
        real = r[np.abs(r.imag) <= 1e-9 * (1 + np.abs(r.real))].real
        times.extend(float(x) for x in real if 0.0 <= x <= T)
    return np.array(times)


def _force_polynomials(primitive: Primitive, i: int, mass: float, damping: float, offset):
    """F_k(t) = m̃ a_k + d v_k + f_b,k of candidate i, one polynomial per axis."""
    p = axis_polynomials(primitive, i)
    return [mass * pk.deriv(2) + damping * pk.deriv(1) + float(o) for pk, o in zip(p, offset)]


def force_extrema(
    primitive: Primitive, i: int, mass: float, damping: float, omega: float, offset=(0, 0, 0)
):
    """(max ‖F‖, min ‖F‖, max (‖Ḟ‖² − ω²‖F‖²), times used) of candidate i on [0, T]."""
    T = float(primitive.duration[i])
    F = _force_polynomials(primitive, i, mass, damping, offset)
    dF = [f.deriv() for f in F]
    norm2 = F[0] ** 2 + F[1] ** 2 + F[2] ** 2
    rate = dF[0] ** 2 + dF[1] ** 2 + dF[2] ** 2 - omega**2 * norm2
    times = np.concatenate(
        [np.linspace(0.0, T, SAMPLES), critical_times(norm2, T), critical_times(rate, T)]
    )
    n2 = norm2(times)
    return float(np.sqrt(n2.max())), float(np.sqrt(max(n2.min(), 0.0))), float(rate(times).max())


def force_values(
    primitive: Primitive, i: int, t: float, mass: float, damping: float, offset=(0, 0, 0)
):
    """(‖F(t)‖, ‖Ḟ(t)‖) of candidate i."""
    polys = _force_polynomials(primitive, i, mass, damping, offset)
    F = np.array([f(t) for f in polys])
    dF = np.array([f.deriv()(t) for f in polys])
    return float(np.linalg.norm(F)), float(np.linalg.norm(dF))


def plane_maximum(primitive: Primitive, i: int, normal, offset: float) -> float:
    """max over [0, T] of n·p(t) − offset for candidate i (samples + analytic extrema)."""
    T = float(primitive.duration[i])
    p = axis_polynomials(primitive, i)
    q = normal[0] * p[0] + normal[1] * p[1] + normal[2] * p[2] - offset
    times = np.concatenate([np.linspace(0.0, T, SAMPLES), critical_times(q, T)])
    return float(q(times).max())


def obstacle_clearance(
    primitive: Primitive,
    spheres: tuple[SphereObstacle, ...],
    cylinders: tuple[CylinderObstacle, ...],
    vehicle_radius: float,
    samples: int = 4001,
) -> np.ndarray:
    """Sampled minimum clearance per candidate (N,) [m] (the definition in collision.py)."""
    ts = primitive.sample_times(samples)  # (N, S)
    P = primitive.position(ts)  # (N, S, 3)
    out = np.full(ts.shape, np.inf)
    for s in spheres:
        c = np.asarray(s.center) + np.asarray(s.velocity) * ts[..., None]
        out = np.minimum(out, np.linalg.norm(P - c, axis=-1) - s.radius - vehicle_radius)
    for cyl in cylinders:
        vx, vy, vz = cyl.velocity
        cx = cyl.center[0] + vx * ts
        cy = cyl.center[1] + vy * ts
        top = cyl.z_range[0] + vz * ts
        bottom = cyl.z_range[1] + vz * ts
        rho = np.hypot(P[..., 0] - cx, P[..., 1] - cy) - cyl.radius
        d = np.maximum(rho, np.maximum(top - P[..., 2], P[..., 2] - bottom))
        out = np.minimum(out, d - vehicle_radius)
    return out.min(axis=1)


def clearance_at(
    primitive: Primitive,
    i: int,
    t: float,
    spheres: tuple[SphereObstacle, ...],
    cylinders: tuple[CylinderObstacle, ...],
    vehicle_radius: float,
) -> float:
    """Clearance of candidate i at time t [m]."""
    tt = np.zeros(len(primitive))
    tt[i] = t
    p = primitive.position(tt)[i]
    best = np.inf
    for s in spheres:
        c = np.asarray(s.center) + np.asarray(s.velocity) * t
        best = min(best, float(np.linalg.norm(p - c)) - s.radius - vehicle_radius)
    for cyl in cylinders:
        o = cyl.at(t)
        rho = float(np.hypot(p[0] - o.center[0], p[1] - o.center[1])) - o.radius
        d = max(rho, o.z_range[0] - p[2], p[2] - o.z_range[1])
        best = min(best, d - vehicle_radius)
    return best


def thrust_and_rate_extrema(
    primitive: Primitive, i: int, mass: float, damping: float, offset=(0, 0, 0)
):
    """(max ‖F‖, min ‖F‖, max ‖Ḟ‖/‖F‖) of candidate i on [0, T] (samples + analytic extrema)."""
    T = float(primitive.duration[i])
    F = _force_polynomials(primitive, i, mass, damping, offset)
    dF = [f.deriv() for f in F]
    n2 = F[0] ** 2 + F[1] ** 2 + F[2] ** 2
    r2 = dF[0] ** 2 + dF[1] ** 2 + dF[2] ** 2
    # stationary points of r2/n2: r2' n2 − r2 n2' = 0 (plus a cheap exact integer-free check)
    ratio_num = r2.deriv() * n2 - r2 * n2.deriv()
    extra = [0.0, T]
    if np.any(ratio_num.coef != 0):
        r = ratio_num.roots()
        real = r[np.abs(r.imag) <= 1e-9 * (1 + np.abs(r.real))].real
        extra.extend(float(x) for x in real if 0.0 <= x <= T)
    times = np.concatenate([np.linspace(0.0, T, SAMPLES), critical_times(n2, T), extra])
    nn = n2(times)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(nn > 0.0, np.sqrt(r2(times) / nn), np.inf)
    return float(np.sqrt(nn.max())), float(np.sqrt(max(nn.min(), 0.0))), float(ratio.max())
