"""Thrust MRAC: scale the NMPC's collective thrust for an unknown mass (eqs. 15-17).

The paper (Sec. III-B) scales the desired collective thrust T_d of the NMPC by an
adaptive gain k_t so that the vehicle's translational response matches the NMPC's
nominal model eq. 3, whatever payload mass m_P is attached:

    T_a   = k_t T_d                                            (eq. 15)
    v_m'  = T_d z_B / m + g_W + L_t (v - v_m)                  (eq. 16)
    k_t'  = -Gamma_t e_v^T t_d,  e_v = v - v_m,  t_d = T_d z_B (eq. 17)

Sign check of eq. 17 (Appendix, proof of Theorem 1). With the plant with payload
(eq. 10) v' = T_a z_B / (m + m_P) + g_W = b k_t t_d + g_W, b = 1/(m + m_P) > 0, and
k_t* = (m + m_P)/m (so b k_t* = 1/m), subtracting eq. 16 gives

    e_v' = b k_t t_d - t_d/m - L_t e_v = -L_t e_v + b k~_t t_d,  k~_t = k_t - k_t*

(eq. 16 uses T_d, not T_a: that is what makes k_t* = (m + m_P)/m the matching gain).
With V_t = 1/2 e_v^T e_v + b/(2 Gamma_t) k~_t^2,

    V_t' = -e_v^T L_t e_v + b k~_t (e_v^T t_d + k_t'/Gamma_t),

so k_t' = -Gamma_t e_v^T t_d cancels the cross term and V_t' = -e_v^T L_t e_v <= 0.
The paper's sign of eq. 17 is right (intuition: a heavier vehicle falls below the
model, e_v^T t_d < 0, and k_t grows). One slip in the proof: V_t' is only negative
*semi*-definite (it does not contain k~_t), written "< 0" in the paper; Barbalat's
lemma, which the paper invokes, is what gives e_v -> 0, and k_t -> k_t* needs t_d != 0
(true in flight: T_d > 0).

Projection (a deviation the paper does not state): k_t is kept in
[k_t_min, k_t_max] by the standard projection operator, k_t' := 0 whenever k_t sits
on a bound and eq. 17 pushes it outward; in discrete time this is the Euler step
followed by clipping to the bounds. Since k_t* lies inside the bounds, projection
never increases V_t (Lavretsky & Wise 2013, Sec. 11.4), so Theorem 1 still holds.

Discretisation at the inner-loop step dt (2 ms at 500 Hz):
- k_t: forward Euler of eq. 17, then projection.
- v_m: the feed-forward T_d z_B / m + g_W is integrated over the step (exact for
  inputs held over dt, as the plant integrates them), the error-feedback term as
  the exact decay of the observer error, e_v <- exp(-L_t dt) e_v:

      v_m[k+1] = v_m[k] + dt (T_d z_B / m + g_W) + (1 - exp(-L_t dt)) e_v[k]

  This is the exact solution of eq. 16 when the plant moves with the nominal
  model over the step; it keeps e_v = 0 exactly when the plant is nominal, and it
  is stable for every L_t dt (forward Euler needs L_t dt < 2).

State: k_t and v_m. v_m starts at the first measured v after reset (no start-up
transient). Non-finite inputs skip the state update (the estimate is not
poisoned by one bad sample); the outputs are still computed from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightstack.params import ThrustMracParams, VehicleParams


@dataclass(frozen=True, slots=True)
class ThrustMracOutput:
    T_a: float  # adaptive collective thrust command k_t T_d, N (eq. 15)
    k_t: float  # thrust scaling gain used for T_a, 1
    v_m_W: np.ndarray  # reference-model velocity at this sample, m/s (world)
    e_v_W: np.ndarray  # tracking error v - v_m, m/s (world)


class ThrustMrac:
    """Thrust MRAC of eqs. 15-17 with projection of k_t onto [k_t_min, k_t_max]."""

    def __init__(self, params: ThrustMracParams, vehicle: VehicleParams) -> None:
        self.params = params
        self.m = float(vehicle.mass_kg)  # nominal mass m, kg
        self.g = float(vehicle.g_m_s2)  # g_W = [0, 0, -g]
        self.g_W = np.array([0.0, 0.0, -self.g])
        self.Gamma_t = float(params.Gamma_t)
        self.L_t = np.asarray(params.L_t, dtype=float)  # diagonal of L_t, 1/s
        self.k_t_min = float(params.k_t_min)
        self.k_t_max = float(params.k_t_max)
        self._dt = None  # step of the cached factor 1 - exp(-L_t dt)
        self.reset()

    def reset(self) -> None:
        """Back to k_t_init; v_m is re-initialised from the next measured v."""
        self.k_t = float(self.params.k_t_init)
        self._v_m = [0.0, 0.0, 0.0]
        self._started = False

    @property
    def v_m_W(self) -> np.ndarray:
        """Reference-model velocity v_m, m/s (world)."""
        return np.array(self._v_m)

    @v_m_W.setter
    def v_m_W(self, value) -> None:
        self._v_m = _floats3(np.asarray(value, dtype=float))

    def step(
        self, T_d: float, z_B_W: np.ndarray, v_W: np.ndarray, dt: float, freeze: bool = False
    ) -> ThrustMracOutput:
        """One inner-loop sample: T_d from the NMPC, z_B (in W) and v_W measured.

        Returns T_a = k_t T_d with the gain held over [t, t + dt), then advances
        k_t and v_m to t + dt.
        """
        T_a, k_t, e_v, v_m = self.update(T_d, z_B_W, v_W, dt, freeze)
        return ThrustMracOutput(T_a=T_a, k_t=k_t, v_m_W=np.array(v_m), e_v_W=np.array(e_v))

    def update(self, T_d: float, z_B_W, v_W, dt: float, freeze: bool = False):
        """:meth:`step` in plain floats: (T_a, k_t, e_v_W, v_m_W) with the two vectors as
        3-tuples (what the flight stack's 500 Hz path uses; ``step`` wraps it)."""
        # Plain floats: a few 3-vectors per sample, where numpy calls cost more than the
        # arithmetic (bench/perf.py's inner step). The same equations as written above.
        T_d = float(T_d)
        z0, z1, z2 = _floats3(z_B_W)
        v0, v1, v2 = _floats3(v_W)
        finite = _finite(T_d, z0, z1, z2, v0, v1, v2)
        if not self._started and finite:
            self._v_m = [v0, v1, v2]  # start on the measured velocity: e_v = 0
            self._started = True

        k_t = self.k_t
        v_m = self._v_m
        m0, m1, m2 = v_m
        T_a = k_t * T_d  # eq. 15: T_a = k_t T_d
        t0, t1, t2 = T_d * z0, T_d * z1, T_d * z2  # t_d = T_d z_B, N (world)
        e0, e1, e2 = v0 - m0, v1 - m1, v2 - m2  # e_v = v - v_m

        if finite and dt > 0.0:
            # eq. 17: k_t' = -Gamma_t e_v^T t_d, with projection onto [k_t_min, k_t_max]
            k_t_dot = -self.Gamma_t * (e0 * t0 + e1 * t1 + e2 * t2)
            if (k_t <= self.k_t_min and k_t_dot < 0.0) or (k_t >= self.k_t_max and k_t_dot > 0.0):
                k_t_dot = 0.0
            if not freeze:  # freeze: hold k_t, keep the reference model running
                self.k_t = min(max(k_t + dt * k_t_dot, self.k_t_min), self.k_t_max)
            # eq. 16: v_m' = T_d z_B / m + g + L_t (v - v_m), discretised as above
            if dt != self._dt:  # 1 - exp(-L_t dt), cached for the fixed step
                self._dt, self._c_L = dt, (-np.expm1(-self.L_t * dt)).tolist()
            c0, c1, c2 = self._c_L
            m, g = self.m, self.g
            self._v_m = [m0 + dt * (t0 / m) + c0 * e0, m1 + dt * (t1 / m) + c1 * e1,
                         m2 + dt * (t2 / m - g) + c2 * e2]

        return T_a, k_t, (e0, e1, e2), v_m


def _floats3(v) -> list[float]:
    return v.tolist() if type(v) is np.ndarray else [float(x) for x in v]


def _finite(*xs: float) -> bool:
    """All finite (x - x is 0 for a finite x, NaN for NaN and the infinities)."""
    return all(x - x == 0.0 for x in xs)
