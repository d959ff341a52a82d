"""Wind: determinism, gust profiles, and Dryden statistics against the analytic spectra."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from sim_vehicles.wind import WindField, dryden_autocorrelation, dryden_filters, gust_enu_m_s
from tcpf_core.vehicle_model import Gust, TurbulenceParams, WindParams

TURB = TurbulenceParams(intensity_m_s=1.5, length_scale_m=5.0, reference_airspeed_m_s=5.0)


def test_steady_wind_is_constant_and_in_ned() -> None:
    wf = WindField(WindParams(steady_enu_m_s=(3.0, -2.0, 0.5)), 1)
    for t in (0.0, 1.234, 100.0):
        assert wf.wind_enu_m_s(t) == (3.0, -2.0, 0.5)
        assert wf.wind_ned_m_s(t) == (-2.0, 3.0, -0.5)


def test_one_minus_cosine_gust() -> None:
    g = Gust(start_s=2.0, duration_s=4.0, peak_enu_m_s=(4.0, 0.0, -2.0))
    assert gust_enu_m_s((g,), 1.99) == (0.0, 0.0, 0.0)
    assert gust_enu_m_s((g,), 6.01) == (0.0, 0.0, 0.0)
    mid = gust_enu_m_s((g,), 4.0)
    assert mid[0] == pytest.approx(4.0) and mid[2] == pytest.approx(-2.0)
    quarter = gust_enu_m_s((g,), 3.0)
    assert quarter[0] == pytest.approx(2.0)  # (1 - cos(pi/2)) / 2 = 1/2
    ts = np.linspace(2.0, 6.0, 40001)
    area = np.trapezoid([gust_enu_m_s((g,), t)[0] for t in ts], ts)
    assert area == pytest.approx(4.0 * 4.0 / 2.0, rel=1e-6)  # mean of (1 - cos)/2 is 1/2
    # Gusts add up.
    assert gust_enu_m_s((g, g), 4.0)[0] == pytest.approx(8.0)


def test_turbulence_is_deterministic_per_seed_and_vehicle() -> None:
    p = WindParams(turbulence=TURB, seed=7)
    a = [WindField(p, 3).wind_enu_m_s(t) for t in (0.0, 5.0, 33.3)]
    b = [WindField(p, 3).wind_enu_m_s(t) for t in (0.0, 5.0, 33.3)]
    other_vehicle = [WindField(p, 4).wind_enu_m_s(t) for t in (0.0, 5.0, 33.3)]
    p8 = WindParams(turbulence=TURB, seed=8)
    other_seed = [WindField(p8, 3).wind_enu_m_s(t) for t in (0.0, 5.0, 33.3)]
    assert a == b
    assert a != other_vehicle and a != other_seed


def test_query_order_does_not_matter() -> None:
    p = WindParams(steady_enu_m_s=(2.0, 1.0, 0.0), turbulence=TURB, seed=1)
    times = [k * 0.0537 for k in range(600)]
    sequential = WindField(p, 2)
    want = [sequential.wind_enu_m_s(t) for t in times]
    shuffled = list(enumerate(times))
    random.Random(5).shuffle(shuffled)
    wf = WindField(p, 2, block_samples=256, cached_blocks=2)  # forces regeneration
    for k, t in shuffled:
        assert wf.wind_enu_m_s(t) == want[k]


def test_exact_discretisation_of_the_longitudinal_filter() -> None:
    h = 0.01
    fu, _, _ = dryden_filters(TURB, 5.0, h)
    tau = TURB.length_scale_m / 5.0
    a = math.exp(-h / tau)
    assert fu.phi[0, 0] == pytest.approx(a, rel=1e-12)
    # Output variance is stationary: c² (a² P + Qd) = c² P = σ².
    c = fu.output[0]
    p_stat = fu.stationary_chol[0, 0] ** 2
    assert c * c * p_stat == pytest.approx(TURB.intensity_m_s**2, rel=1e-12)
    assert fu.noise_chol[0, 0] ** 2 == pytest.approx(p_stat * (1 - a * a), rel=1e-9)


@pytest.fixture(scope="module")
def east_wind_series() -> tuple[np.ndarray, float, float]:
    """Turbulence samples (minus the steady wind) under a 5 m/s east wind, 1500 s at 100 Hz."""
    steady = (5.0, 0.0, 0.0)
    wf = WindField(WindParams(steady_enu_m_s=steady, turbulence=TURB, seed=11), 1)
    h = 0.01
    w = np.array([wf.wind_enu_m_s(k * h) for k in range(150_000)]) - np.array(steady)
    return w, h, wf.speed_m_s


@pytest.mark.parametrize(("axis", "component"), [(0, "u"), (1, "v"), (2, "w")])
def test_dryden_variance_and_autocorrelation(east_wind_series, axis: int, component: str) -> None:
    # Steady wind towards the east: u is east, v is north (to its left), w is up.
    w, h, speed = east_wind_series
    s = w[:, axis]
    sigma = TURB.intensity_m_s
    assert np.var(s) == pytest.approx(sigma**2, rel=0.15)
    for lag_s in (0.25, 0.5, 1.0, 2.0):
        k = round(lag_s / h)
        r = float(np.mean(s[:-k] * s[k:]))
        want = dryden_autocorrelation(component, lag_s, sigma, TURB.length_scale_m, speed)
        assert r == pytest.approx(want, abs=0.15 * sigma**2)
    # The v/w shape (1 - ξ/2L) makes them decorrelate faster than u: at ξ = 2L, R = 0.
    if component != "u":
        k = round(2.0 * TURB.length_scale_m / speed / h)
        assert abs(float(np.mean(s[:-k] * s[k:]))) < 0.1 * sigma**2


def test_turbulence_components_are_uncorrelated(east_wind_series) -> None:
    w, _, _ = east_wind_series
    c = np.corrcoef(w.T)
    assert np.max(np.abs(c - np.eye(3))) < 0.1


def test_turbulence_starts_stationary() -> None:
    # The value at t = 0 across many noise streams already has variance σ².
    p = WindParams(turbulence=TURB, seed=3)
    v = np.array([WindField(p, k, block_samples=8).wind_enu_m_s(0.0) for k in range(1, 601)])
    assert np.var(v[:, 1]) == pytest.approx(TURB.intensity_m_s**2, rel=0.2)
    assert abs(np.mean(v[:, 1])) < 0.2
