"""Closed-form minimum-jerk motion primitives, batched over candidates.

Mueller, Hehn & D'Andrea (2015), "A computationally efficient motion primitive for
quadrocopter trajectory generation", T-RO 31(6). Per world axis the primitive minimises
``J = (1/T) ∫₀ᵀ j(t)² dt`` subject to the start state (p0, v0, a0) and any subset of the end
state (pf, vf, af). The optimal jerk is ``j(t) = γ + β t + α t²/2``, so

    p(t) = p0 + v0 t + a0 t²/2 + γ t³/6 + β t⁴/24 + α t⁵/120.

Structure (after Mueller's RapidTrajectoryGenerator): :func:`axis_coefficients` is the
per-axis core (it works on arrays of any shape, one scalar axis per element); :func:`generate`
is the thin generator that validates a batch of N three-axis candidates and composes them into
a :class:`Primitive`. Shapes: ``N`` candidates first, then the axis (3) — ``(N, 3)``.

Free end components: a NaN in ``pf``, ``vf`` or ``af`` marks that component as unconstrained.
All 8 fixed/free combinations per axis are supported; the free ones satisfy the natural boundary
conditions of the optimal control problem (free p: α = 0, free v: j̇(T) = 0, free a: j(T) = 0).

Units: positions m, velocities m/s, accelerations m/s², jerk m/s³, time s, cost m²/s⁶.
Frames: whatever frame the inputs are in (the stack uses world NED throughout).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Dimensionless gain matrices per end-constraint case, indexed by
# case = 4·[p fixed] + 2·[v fixed] + 1·[a fixed]. With x = (Δp, T Δv, T² Δa):
#     α T⁵ = K[0]·x,   β T⁴ = K[1]·x,   γ T³ = K[2]·x.
# Each row set is docs/design.md §4 rewritten in these scaled variables.
_GAINS = np.zeros((8, 3, 3))
_GAINS[0b111] = [[720.0, -360.0, 60.0], [-360.0, 168.0, -24.0], [60.0, -24.0, 3.0]]
_GAINS[0b110] = [[320.0, -120.0, 0.0], [-200.0, 72.0, 0.0], [40.0, -12.0, 0.0]]
_GAINS[0b101] = [[45.0, 0.0, -7.5], [-45.0, 0.0, 7.5], [15.0, 0.0, -1.5]]
_GAINS[0b011] = [[0.0, 0.0, 0.0], [0.0, -12.0, 6.0], [0.0, 6.0, -2.0]]
_GAINS[0b100] = [[20.0, 0.0, 0.0], [-20.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
_GAINS[0b010] = [[0.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 3.0, 0.0]]
_GAINS[0b001] = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
_GAINS.setflags(write=False)
_ALL_FIXED = 0b111


def _combine(weights: FloatArray, x: tuple[FloatArray, FloatArray, FloatArray]) -> FloatArray:
    """Σ_i weights[i]·x[i] with scalar weights, skipping zero weights."""
    out: FloatArray | None = None
    for w, xi in zip(weights, x):
        if w != 0.0:
            term = xi * w
            out = term if out is None else out + term
    return np.zeros_like(x[0]) if out is None else out


def _scaled_coefficients(
    dp: ArrayLike, dv: ArrayLike, da: ArrayLike, duration: ArrayLike, case: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(α T⁵, β T⁴, γ T³) [m] of one axis: the dimensionless gains applied to (Δp, TΔv, T²Δa)."""
    T = np.asarray(duration, dtype=np.float64)
    x0, x1, x2 = np.broadcast_arrays(
        np.asarray(dp, dtype=np.float64),
        np.asarray(dv, dtype=np.float64) * T,
        np.asarray(da, dtype=np.float64) * (T * T),
    )
    x = (x0, x1, x2)
    case_arr = np.asarray(case)
    if case_arr.size == 0 or np.all(case_arr == case_arr.flat[0]):
        gains = _GAINS[int(case_arr.flat[0]) if case_arr.size else _ALL_FIXED]
        a, b, g = (_combine(gains[r], x) for r in range(3))
    else:
        G = _GAINS[case_arr]  # (..., 3, 3)
        a, b, g = (G[..., r, 0] * x0 + G[..., r, 1] * x1 + G[..., r, 2] * x2 for r in range(3))
    return a, b, g


def axis_coefficients(
    dp: ArrayLike,
    dv: ArrayLike,
    da: ArrayLike,
    duration: ArrayLike,
    case: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-axis core: jerk coefficients (α [m/s⁵], β [m/s⁴], γ [m/s³]) of one axis.

    ``dp = pf − p0 − v0 T − a0 T²/2``, ``dv = vf − v0 − a0 T``, ``da = af − a0`` (any finite
    value where the component is free; it is ignored), ``duration`` T > 0 and the constraint
    ``case`` (see ``_GAINS``) broadcast elementwise. No validation: callers validate.
    """
    T = np.asarray(duration, dtype=np.float64)
    a, b, g = _scaled_coefficients(dp, dv, da, T, case)
    inv_t = 1.0 / T
    inv_t3 = inv_t * inv_t * inv_t
    return a * (inv_t3 * inv_t * inv_t), b * (inv_t3 * inv_t), g * inv_t3


def _scaled_cost(a: FloatArray, b: FloatArray, g: FloatArray) -> FloatArray:
    """J·T⁶ from the scaled coefficients (A, B, G) = (α T⁵, β T⁴, γ T³) [m²]."""
    return g * g + b * g + (b * b + a * g) / 3.0 + a * b / 4.0 + a * a / 20.0


def axis_cost(
    alpha: ArrayLike, beta: ArrayLike, gamma: ArrayLike, duration: ArrayLike
) -> FloatArray:
    """Mueller's per-axis cost ``J = (1/T) ∫₀ᵀ j² dt`` [m²/s⁶] (not scaled by T²)."""
    a = np.asarray(alpha, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    g = np.asarray(gamma, dtype=np.float64)
    T = np.asarray(duration, dtype=np.float64)
    T2 = T * T
    return (
        g * g
        + b * g * T
        + (b * b + a * g) * T2 / 3.0
        + a * b * T2 * T / 4.0
        + a * a * T2 * T2 / 20.0
    )


@dataclass(frozen=True)
class Primitive:
    """A batch of N three-axis minimum-jerk primitives (arrays are read-only).

    Evaluation methods accept ``t`` of shape ``(N,)`` (one time per candidate, returns
    ``(N, 3)``) or ``(N, K)`` (K times per candidate, returns ``(N, K, 3)``); a scalar or
    ``(K,)``-shaped ``t`` is *not* accepted to avoid silent broadcasting mistakes — use
    :meth:`sample_times`. Times outside [0, T] evaluate the polynomial's extension.
    """

    p0: FloatArray  # (N, 3) [m]
    v0: FloatArray  # (N, 3) [m/s]
    a0: FloatArray  # (N, 3) [m/s²]
    alpha: FloatArray  # (N, 3) [m/s⁵]
    beta: FloatArray  # (N, 3) [m/s⁴]
    gamma: FloatArray  # (N, 3) [m/s³]
    duration: FloatArray  # (N,) [s]
    cost: FloatArray  # (N,) Σ_k (1/T)∫ j_k² [m²/s⁶]

    def __len__(self) -> int:
        return int(self.duration.shape[0])

    # ---- evaluation ----
    def _times(self, t: ArrayLike) -> tuple[FloatArray, bool]:
        tt = np.asarray(t, dtype=np.float64)
        n = len(self)
        if tt.ndim == 1 and tt.shape[0] == n:
            return tt[:, None, None], True  # (N, 1, 1)
        if tt.ndim == 2 and tt.shape[0] == n:
            return tt[:, :, None], False  # (N, K, 1)
        raise ValueError(f"t must have shape ({n},) or ({n}, K), got {tt.shape}")

    def _eval(self, t: ArrayLike, coeffs: list[FloatArray]) -> FloatArray:
        tt, squeeze = self._times(t)
        out = np.zeros(np.broadcast_shapes(tt.shape, (len(self), 1, 3)))
        for c in reversed(coeffs):  # Horner, coefficients in ascending powers, each (N, 3)
            out = out * tt + c[:, None, :]
        return out[:, 0, :] if squeeze else out

    def position(self, t: ArrayLike) -> FloatArray:
        """Position [m] at times t [s] after the start: (N, 3) or (N, K, 3)."""
        return self._eval(t, self.coefficients(0))

    def velocity(self, t: ArrayLike) -> FloatArray:
        """Velocity [m/s] at times t [s]: (N, 3) or (N, K, 3)."""
        return self._eval(t, self.coefficients(1))

    def acceleration(self, t: ArrayLike) -> FloatArray:
        """Acceleration [m/s²] at times t [s]: (N, 3) or (N, K, 3)."""
        return self._eval(t, self.coefficients(2))

    def jerk(self, t: ArrayLike) -> FloatArray:
        """Jerk [m/s³] at times t [s]: (N, 3) or (N, K, 3)."""
        return self._eval(t, self.coefficients(3))

    def snap(self, t: ArrayLike) -> FloatArray:
        """Snap (derivative of jerk) [m/s⁴] at times t [s]: (N, 3) or (N, K, 3)."""
        return self._eval(t, self.coefficients(4))

    def coefficients(self, derivative: int = 0) -> list[FloatArray]:
        """Polynomial coefficients of the given derivative in ascending powers of t.

        Returns a list ``[c0, c1, ...]`` of (N, 3) arrays so that the derivative equals
        ``Σ_i c_i t^i``. ``derivative`` 0 = position (degree 5) … 5 = d⁵p/dt⁵ = α (degree 0).
        """
        base = [
            self.p0,
            self.v0,
            self.a0 / 2.0,
            self.gamma / 6.0,
            self.beta / 24.0,
            self.alpha / 120.0,
        ]
        if not 0 <= derivative <= 5:
            raise ValueError(f"derivative must be in 0..5, got {derivative}")
        coeffs = base
        for _ in range(derivative):
            coeffs = [c * float(i) for i, c in enumerate(coeffs)][1:]
        return coeffs

    def sample_times(self, count: int) -> FloatArray:
        """``count`` equally spaced times from 0 to T per candidate: (N, count) [s]."""
        return self.duration[:, None] * np.linspace(0.0, 1.0, count)[None, :]

    def end_state(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(position, velocity, acceleration) at t = T, each (N, 3)."""
        T = self.duration
        return self.position(T), self.velocity(T), self.acceleration(T)

    def take(self, index: ArrayLike) -> Primitive:
        """The sub-batch selected by an integer index array or boolean mask."""
        idx = np.asarray(index)
        return Primitive(
            p0=self.p0[idx],
            v0=self.v0[idx],
            a0=self.a0[idx],
            alpha=self.alpha[idx],
            beta=self.beta[idx],
            gamma=self.gamma[idx],
            duration=self.duration[idx],
            cost=self.cost[idx],
        )


def _as_batch(name: str, value: ArrayLike, n: int, allow_nan: bool) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3 or arr.ndim > 2:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")
    if arr.ndim == 2 and arr.shape[0] not in (1, n):
        raise ValueError(f"{name} has {arr.shape[0]} rows but the batch has N = {n}")
    arr = np.broadcast_to(arr.reshape(-1, 3), (n, 3))
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        what = "infinite values (NaN marks a free component)" if allow_nan else "non-finite values"
        raise ValueError(f"{name} has {what}, first at candidate {row}")
    return arr


def generate(
    p0: ArrayLike,
    v0: ArrayLike,
    a0: ArrayLike,
    pf: ArrayLike,
    vf: ArrayLike,
    af: ArrayLike,
    T: ArrayLike,
) -> Primitive:
    """Minimum-jerk primitives for a batch of N candidates.

    Start states ``p0, v0, a0`` and end states ``pf, vf, af`` are (N, 3) or (3,) (broadcast
    over the batch); NaN in an end state marks that component free. ``T`` is (N,) or scalar,
    each > 0 and finite [s]. N is taken from T if it is an array, else from the largest
    leading dimension among the states. Raises ValueError naming the offending input.
    """
    T_arr = np.asarray(T, dtype=np.float64)
    if T_arr.ndim > 1:
        raise ValueError(f"T must be a scalar or have shape (N,), got {T_arr.shape}")
    states = {"p0": p0, "v0": v0, "a0": a0, "pf": pf, "vf": vf, "af": af}
    if T_arr.ndim == 1:
        n = T_arr.shape[0]
    else:
        n = max([np.shape(v)[0] for v in states.values() if np.ndim(v) == 2], default=1)
    T_b = np.broadcast_to(T_arr, (n,))
    if not np.all(np.isfinite(T_b)) or np.any(T_b <= 0.0):
        bad = np.flatnonzero(~(np.isfinite(T_b) & (T_b > 0.0)))
        raise ValueError(
            f"T must be finite and > 0 [s]; candidate {int(bad[0])} has T = {T_b[bad[0]]!r}"
        )
    s0 = [_as_batch(k, states[k], n, allow_nan=False) for k in ("p0", "v0", "a0")]
    sf = [_as_batch(k, states[k], n, allow_nan=True) for k in ("pf", "vf", "af")]
    P0, V0, A0 = s0
    PF, VF, AF = sf

    Tc = T_b[:, None]  # (N, 1)
    fixed_p, fixed_v, fixed_a = (~np.isnan(x) for x in sf)
    case = 4 * fixed_p.astype(np.int8) + 2 * fixed_v.astype(np.int8) + fixed_a.astype(np.int8)
    if case.size and np.all(case == _ALL_FIXED):
        dp = PF - P0 - V0 * Tc - 0.5 * A0 * Tc * Tc
        dv = VF - V0 - A0 * Tc
        da = AF - A0
    else:
        dp = np.where(fixed_p, PF - P0 - V0 * Tc - 0.5 * A0 * Tc * Tc, 0.0)
        dv = np.where(fixed_v, VF - V0 - A0 * Tc, 0.0)
        da = np.where(fixed_a, AF - A0, 0.0)
    A, B, G = _scaled_coefficients(dp, dv, da, Tc, case)
    inv_t = 1.0 / Tc
    inv_t3 = inv_t * inv_t * inv_t
    alpha, beta, gamma = A * (inv_t3 * inv_t * inv_t), B * (inv_t3 * inv_t), G * inv_t3
    cost = _scaled_cost(A, B, G).sum(axis=1) * (inv_t3 * inv_t3)[:, 0]
    out = Primitive(
        p0=np.array(P0),
        v0=np.array(V0),
        a0=np.array(A0),
        alpha=alpha,
        beta=beta,
        gamma=gamma,
        duration=np.array(T_b),
        cost=cost,
    )
    for arr in (out.p0, out.v0, out.a0, out.alpha, out.beta, out.gamma, out.duration, out.cost):
        arr.setflags(write=False)
    return out
