"""link.csi: the pilot least-squares estimate and the leader's knowledge of its error, by hand and by their law.

Oracles: link/csi.py's docstring: Hhat = (H T + V) T^-1 with T = sqrt(P) I, i.e. Hhat = H + V / sqrt(P); with H and
V i.i.d. N(0, 1), E[H | Hhat] = kappa Hhat and Var[H | Hhat] = sigma_e^2 with kappa = P / (P + 1),
sigma_e^2 = 1 / (P + 1) (Gaussian conditioning, checked here on 400,000 draws: the regression slope of H on Hhat
and its residual variance, within 6 standard errors); perfect CSI and a direct medium: kappa = 1,
sigma_e^2 = 0, Hhat = H.  10 dBW is 10 W.  These replace, in the mutation selection, the slow hypothesis property
of tests/test_properties.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from link.csi import csi_stats, estimate, pilot_estimate


def channel(**over):
    return scenario({"channel": {"n_t": 9, **over}}).channel


def test_pilot_estimate_by_hand():
    h = np.array([[1.0, -2.0], [0.5, 0.0]])
    v = np.array([[2.0, 2.0], [-4.0, 1.0]])
    np.testing.assert_allclose(pilot_estimate(h, v, 4.0), h + v / 2.0, rtol=1e-15)
    np.testing.assert_allclose(pilot_estimate(h[None], v[None], 100.0), (h + v / 10.0)[None], rtol=1e-15)


def test_estimate_under_each_csi_mode():
    rng = np.random.default_rng(1)
    h, v = rng.standard_normal((2, 9, 9)), rng.standard_normal((2, 9, 9))
    np.testing.assert_array_equal(estimate(channel(csi="perfect"), h, v), h)
    np.testing.assert_allclose(estimate(channel(csi="pilot", pilot_power_dbw=10.0), h, v), h + v / np.sqrt(10.0),
                               rtol=1e-14)


@pytest.mark.parametrize("dbw,kappa,err", [(10.0, 10.0 / 11.0, 1.0 / 11.0), (0.0, 0.5, 0.5)])
def test_csi_stats_of_a_pilot(dbw, kappa, err):
    s = csi_stats(channel(csi="pilot", pilot_power_dbw=dbw))
    assert s.kappa == pytest.approx(kappa, rel=1e-14) and s.error_var == pytest.approx(err, rel=1e-14)
    assert s.kappa + s.error_var == pytest.approx(1.0, rel=1e-15)


def test_perfect_csi_and_a_direct_medium_know_the_channel():
    for ch in (channel(csi="perfect"), channel(csi="pilot", pilot_power_dbw=3.0, medium="direct")):
        s = csi_stats(ch)
        assert (s.kappa, s.error_var) == (1.0, 0.0)


@pytest.mark.parametrize("dbw", [0.0, 6.0])
def test_the_estimate_has_the_stated_posterior(dbw):
    ch = channel(csi="pilot", pilot_power_dbw=dbw)
    n = 400_000
    rng = np.random.default_rng(23)
    h, v = rng.standard_normal(n), rng.standard_normal(n)
    hhat = estimate(ch, h, v)
    s = csi_stats(ch)
    slope = float(hhat @ h / (hhat @ hhat))
    resid = h - s.kappa * hhat
    # slope's standard error sqrt(sigma_e^2 / sum hhat^2); the residual variance's sqrt(2 / n) sigma_e^2
    assert abs(slope - s.kappa) < 6.0 * np.sqrt(s.error_var / float(hhat @ hhat))
    assert abs(resid.var() - s.error_var) < 6.0 * np.sqrt(2.0 / n) * s.error_var
    assert abs(float(resid @ hhat) / n) < 6.0 * np.sqrt(s.error_var * float(hhat @ hhat)) / n
