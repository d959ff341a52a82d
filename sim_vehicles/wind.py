"""Wind at a vehicle: steady + discrete (1 − cos) gusts + Dryden turbulence, seeded.

The turbulence is the MIL-F-8785C Dryden model in its isotropic form (σ_u = σ_v = σ_w = σ,
L_u = L_v = L_w = L), turned into time by Taylor's frozen-turbulence hypothesis with
τ = L / V, V the steady wind speed or :attr:`TurbulenceParams.reference_airspeed_m_s` if
larger:

* longitudinal u (along the steady wind, north when calm): ``σ √(2τ/π) / (1 + τ s)``,
  autocorrelation ``σ² exp(−ξ/L)``;
* lateral v (horizontal, 90° to the left of u) and vertical w (up):
  ``σ √(τ/π) (1 + √3 τ s) / (1 + τ s)²``, autocorrelation ``σ² exp(−ξ/L) (1 − ξ/(2L))``.

Each filter is discretised *exactly* on a fixed grid of ``sample_period_s`` (the state
transition ``expm(A h)`` and the exact process-noise covariance by Van Loan's method) and
started in its stationary distribution, so samples have exactly the Dryden covariance at
the grid points; between grid points the wind is interpolated linearly. The noise of
vehicle ``i`` is drawn from ``SeedSequence([seed, i])``: :meth:`WindField.wind_enu_m_s` is a
deterministic function of (parameters, vehicle id, t), whatever the order of the queries
(monotone queries are cheap; going back before the cached window regenerates from t = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from sim_vehicles.rotations import Vec3
from tcpf_core.vehicle_model import Gust, TurbulenceParams, WindParams

__all__ = [
    "DrydenFilter",
    "WindField",
    "dryden_autocorrelation",
    "dryden_filters",
    "gust_enu_m_s",
]


def gust_enu_m_s(gusts: tuple[Gust, ...], t_s: float) -> Vec3:
    """Sum of the (1 − cos) gusts active at ``t_s``, ENU m/s."""
    e = n = u = 0.0
    for g in gusts:
        s = t_s - g.start_s
        if 0.0 <= s <= g.duration_s:
            f = 0.5 * (1.0 - math.cos(2.0 * math.pi * s / g.duration_s))
            e += f * g.peak_enu_m_s[0]
            n += f * g.peak_enu_m_s[1]
            u += f * g.peak_enu_m_s[2]
    return (e, n, u)


def dryden_autocorrelation(
    component: str, lag_s: float, sigma_m_s: float, length_m: float, speed_m_s: float
) -> float:
    """Analytic Dryden autocorrelation of ``component`` ("u", "v" or "w") at a time lag."""
    xi = abs(lag_s) * speed_m_s / length_m
    if component == "u":
        return sigma_m_s**2 * math.exp(-xi)
    if component in ("v", "w"):
        return sigma_m_s**2 * math.exp(-xi) * (1.0 - 0.5 * xi)
    raise ValueError(f"component must be 'u', 'v' or 'w', got {component!r}")


@dataclass(frozen=True)
class DrydenFilter:
    """An exactly discretised Dryden forming filter ``x⁺ = Φ x + Lq n``, ``y = c · x``."""

    phi: NDArray[np.float64]
    """State transition over one sample, (k, k)."""
    noise_chol: NDArray[np.float64]
    """Cholesky factor of the discrete process-noise covariance, (k, k)."""
    output: NDArray[np.float64]
    """Output row scaled so that the stationary output variance is σ², (k,)."""
    stationary_chol: NDArray[np.float64]
    """Cholesky factor of the stationary state covariance, (k, k)."""


def _discretise(
    a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64], sigma: float, h: float
) -> DrydenFilter:
    k = a.shape[0]
    q = b @ b.T
    # Van Loan: expm([[-A, Q], [0, A^T]] h) = [[., Φ^-1 Qd], [0, Φ^T]].
    m = np.zeros((2 * k, 2 * k))
    m[:k, :k] = -a
    m[:k, k:] = q
    m[k:, k:] = a.T
    e = scipy.linalg.expm(m * h)
    phi = e[k:, k:].T
    qd = phi @ e[:k, k:]
    qd = 0.5 * (qd + qd.T)
    p = scipy.linalg.solve_continuous_lyapunov(a, -q)
    p = 0.5 * (p + p.T)
    var = float(c @ p @ c)
    scale = sigma / math.sqrt(var)
    return DrydenFilter(
        phi=phi,
        noise_chol=np.linalg.cholesky(qd),
        output=c * scale,
        stationary_chol=np.linalg.cholesky(p),
    )


def dryden_filters(
    turbulence: TurbulenceParams, speed_m_s: float, sample_period_s: float
) -> tuple[DrydenFilter, DrydenFilter, DrydenFilter]:
    """The (u, v, w) forming filters of ``turbulence`` at airspeed ``speed_m_s``."""
    tau = turbulence.length_scale_m / speed_m_s
    sigma = turbulence.intensity_m_s
    a1 = np.array([[-1.0 / tau]])
    b1 = np.array([[1.0]])
    c1 = np.array([1.0])
    a2 = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    b2 = np.array([[0.0], [1.0]])
    c2 = np.array([1.0 / tau**2, math.sqrt(3.0) / tau])
    fu = _discretise(a1, b1, c1, sigma, sample_period_s)
    fv = _discretise(a2, b2, c2, sigma, sample_period_s)
    return fu, fv, fv


class WindField:
    """The wind seen by one vehicle, a deterministic function of time.

    Parameters
    ----------
    params
        Steady wind, gusts and turbulence (the scenario's ``[wind]``).
    vehicle_id
        Selects the turbulence noise stream ``SeedSequence([seed, vehicle_id])``.
    sample_period_s
        Grid of the turbulence samples, s.
    block_samples
        Samples generated at a time; the last ``cached_blocks`` blocks are kept.
    """

    def __init__(
        self,
        params: WindParams,
        vehicle_id: int,
        *,
        sample_period_s: float = 0.01,
        block_samples: int = 1024,
        cached_blocks: int = 4,
    ) -> None:
        if not sample_period_s > 0.0:
            raise ValueError(f"sample_period_s must be > 0, got {sample_period_s}")
        self.params = params
        self.vehicle_id = vehicle_id
        self._h = sample_period_s
        self._block = block_samples
        self._keep = max(2, cached_blocks)
        steady = params.steady_enu_m_s
        self._steady = (float(steady[0]), float(steady[1]), float(steady[2]))
        self._steady_ned = (self._steady[1], self._steady[0], -self._steady[2])
        horiz = math.hypot(steady[0], steady[1])
        # Turbulence axes in ENU: u along the steady wind (north when calm), v to its left.
        if horiz > 1e-3:
            ue, un = steady[0] / horiz, steady[1] / horiz
        else:
            ue, un = 0.0, 1.0
        self._u_axis = (ue, un)
        self._v_axis = (-un, ue)
        self._turbulent = params.turbulence.intensity_m_s > 0.0
        self.speed_m_s = max(horiz, params.turbulence.reference_airspeed_m_s)
        if self._turbulent:
            self._filters = dryden_filters(params.turbulence, self.speed_m_s, self._h)
        self._reset()

    def _reset(self) -> None:
        self._blocks: dict[int, list[tuple[float, float, float]]] = {}
        self._next_block = 0
        if not self._turbulent:
            return
        seed = self.params.seed % (1 << 64)
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, self.vehicle_id]))
        z = self._rng.standard_normal(5)
        fu, fv, fw = self._filters
        self._xu = fu.stationary_chol @ z[0:1]
        self._xv = fv.stationary_chol @ z[1:3]
        self._xw = fw.stationary_chol @ z[3:5]

    def _generate_block(self) -> None:
        # v and w share one filter (isotropic Dryden); their noises are independent.
        fu, fv, _ = self._filters
        n = self._block
        noise = self._rng.standard_normal((n, 5))
        au = float(fu.phi[0, 0])
        lu = float(fu.noise_chol[0, 0])
        cu = float(fu.output[0])
        (v00, v01), (v10, v11) = fv.phi.tolist()
        (l00, _), (l10, l11) = fv.noise_chol.tolist()
        c0, c1 = fv.output.tolist()
        xu = float(self._xu[0])
        xv0, xv1 = (float(v) for v in self._xv)
        xw0, xw1 = (float(v) for v in self._xw)
        out: list[tuple[float, float, float]] = []
        for nu, nv0, nv1, nw0, nw1 in noise.tolist():
            out.append((cu * xu, c0 * xv0 + c1 * xv1, c0 * xw0 + c1 * xw1))
            xu = au * xu + lu * nu
            xv0, xv1 = (
                v00 * xv0 + v01 * xv1 + l00 * nv0,
                v10 * xv0 + v11 * xv1 + l10 * nv0 + l11 * nv1,
            )
            xw0, xw1 = (
                v00 * xw0 + v01 * xw1 + l00 * nw0,
                v10 * xw0 + v11 * xw1 + l10 * nw0 + l11 * nw1,
            )
        self._xu = np.array([xu])
        self._xv = np.array([xv0, xv1])
        self._xw = np.array([xw0, xw1])
        self._blocks[self._next_block] = out
        self._blocks.pop(self._next_block - self._keep, None)
        self._next_block += 1

    def _sample(self, k: int) -> tuple[float, float, float]:
        b, i = divmod(k, self._block)
        if b not in self._blocks:
            if b < self._next_block:
                self._reset()
            while self._next_block <= b:
                self._generate_block()
        return self._blocks[b][i]

    def turbulence_uvw_m_s(self, t_s: float) -> Vec3:
        """Dryden turbulence (u along the steady wind, v to its left, w up) at ``t_s``, m/s."""
        if not self._turbulent:
            return (0.0, 0.0, 0.0)
        s = max(t_s, 0.0) / self._h
        k = int(s)
        f = s - k
        a = self._sample(k)
        b = self._sample(k + 1)
        g = 1.0 - f
        return (g * a[0] + f * b[0], g * a[1] + f * b[1], g * a[2] + f * b[2])

    def wind_enu_m_s(self, t_s: float) -> Vec3:
        """Total wind (the air's velocity) at time ``t_s``, scenario ENU frame, m/s."""
        if not self._turbulent and not self.params.gusts:
            return self._steady
        se, sn, su = self._steady
        ge, gn, gu = gust_enu_m_s(self.params.gusts, t_s)
        tu, tv, tw = self.turbulence_uvw_m_s(t_s)
        ue, un = self._u_axis
        ve, vn = self._v_axis
        return (
            se + ge + tu * ue + tv * ve,
            sn + gn + tu * un + tv * vn,
            su + gu + tw,
        )

    @property
    def constant_ned_m_s(self) -> Vec3 | None:
        """The wind in NED, m/s, when it does not depend on time (no gusts, no turbulence),
        else ``None``."""
        if not self._turbulent and not self.params.gusts:
            return self._steady_ned
        return None

    def wind_ned_m_s(self, t_s: float) -> Vec3:
        """Total wind at ``t_s`` in NED, m/s."""
        if not self._turbulent and not self.params.gusts:
            return self._steady_ned
        e, n, u = self.wind_enu_m_s(t_s)
        return (n, e, -u)
