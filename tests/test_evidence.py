"""The marginal likelihoods of the diagnosis (taichi_cbr.studies.evidence): no simulation."""

import math

import numpy as np
import pytest

from taichi_cbr.studies import evidence as ev


def _cov(n, rng):
    a = rng.normal(size=(n, n))
    return a @ a.T / n + np.eye(n)


def test_the_t_density_is_the_formula_and_tends_to_the_gaussian():
    rng = np.random.default_rng(1)
    n = 5
    cov = _cov(n, rng)
    r = rng.normal(size=n)
    quad = float(r @ np.linalg.solve(cov, r))
    _, logdet = np.linalg.slogdet(cov)
    gauss = -0.5 * n * math.log(2 * math.pi) - 0.5 * logdet - 0.5 * quad
    assert float(ev.Scatter(cov).log_density(r)) == pytest.approx(gauss, rel=1e-12)
    assert float(ev.Scatter(cov, dof=1e7).log_density(r)) == pytest.approx(gauss, abs=1e-4)
    # one dimension: the Student t with nu degrees of freedom and scale sqrt(s2)
    s2, nu, x = 2.5, 4.0, 1.7
    one = (math.lgamma((nu + 1) / 2) - math.lgamma(nu / 2) - 0.5 * math.log(nu * math.pi * s2)
           - (nu + 1) / 2 * math.log1p(x * x / (nu * s2)))
    assert float(ev.Scatter([[s2]], dof=nu).log_density(np.array([x]))) == pytest.approx(one, rel=1e-12)
    # the multivariate t is scipy's
    from scipy.stats import multivariate_t

    assert float(ev.Scatter(cov, inflation=2.0, dof=3.0).log_density(r)) == pytest.approx(
        float(multivariate_t(loc=np.zeros(n), shape=2.0 * cov, df=3.0).logpdf(r)), rel=1e-10)
    # the inflation scales the covariance
    assert float(ev.Scatter(cov, inflation=3.0).log_density(r)) == pytest.approx(
        float(ev.Scatter(3.0 * cov).log_density(r)), rel=1e-12)
    # heavy tails: a far residual costs less under the t than under the Gaussian
    far = 6.0 * r
    assert float(ev.Scatter(cov, dof=3).log_density(far)) > float(ev.Scatter(cov).log_density(far))


def test_the_force_factor_integrated_out_is_the_rank_one_update():
    rng = np.random.default_rng(2)
    n = 6
    cov = _cov(n, rng)
    m = np.linspace(1.0, 3.0, n)
    y = 1.3 * m + rng.normal(0, 0.3, n)
    sd = 0.25
    for nu in (math.inf, 3.0):
        sc = ev.Scatter(cov, dof=nu, force_factor_sd=sd)
        fast = float(sc.log_density(y - m, m))
        full = ev.Scatter(cov + sd ** 2 * np.outer(m, m), dof=nu).log_density(y - m)
        assert fast == pytest.approx(float(full), rel=1e-10)
        assert sc.log_density_full(y - m, sd ** 2 * np.outer(m, m)) == pytest.approx(fast, rel=1e-10)
    # vectorised over rows
    rows = np.stack([m, 2 * m])
    got = ev.Scatter(cov, force_factor_sd=sd).log_density(y[None, :] - rows, rows)
    assert got.shape == (2,) and got[0] == pytest.approx(float(ev.Scatter(cov, force_factor_sd=sd).log_density(y - m, m)))


def test_grid_prior_weights_hold_the_range():
    u = np.linspace(0.0, 1.0, 11)
    w = ev.grid_prior_weights(u, (0.0, 1.0))
    assert w.sum() == pytest.approx(1.0) and w[0] == pytest.approx(0.05) and w[5] == pytest.approx(0.1)
    # a grid inside a wider range: the end points hold the rest of it
    w = ev.grid_prior_weights(u, (-1.0, 2.0))
    assert w[0] == pytest.approx(1.05 / 3) and w[-1] == pytest.approx(1.05 / 3) and w.sum() == pytest.approx(1.0)
    # points outside the range hold nothing
    w = ev.grid_prior_weights(np.array([-1.0, 0.0, 0.5, 1.0]), (0.0, 1.0))
    assert w[0] == 0.0 and w.sum() == pytest.approx(1.0)


def test_a_family_evidence_pays_for_the_range_it_does_not_need():
    """Occam's factor: a family that holds the baseline's curve at one of 61 points, and nothing
    near it elsewhere, has a lower evidence than the baseline; one that fits far better earns more."""
    rng = np.random.default_rng(3)
    n = 12
    cov = np.eye(n) * 0.01
    m = np.linspace(1, 4, n)
    sc = ev.Scatter(cov, dof=5.0)
    values = np.linspace(0.0, 1.0, 61)
    means = m[None, :] * (1 + 2.0 * values[:, None])  # value 0 is the baseline; 1 triples the force
    w = ev.grid_prior_weights(values, (0.0, 1.0))
    y = m + rng.normal(0, 0.1, n)  # effect-free
    fam = ev.family_evidence(sc, y, means, w)
    base = float(sc.log_density(y - m))
    assert fam["log_evidence"] < base
    assert fam["posterior"].sum() == pytest.approx(1.0) and fam["mode"] <= 2
    y2 = m * 1.6 + rng.normal(0, 0.1, n)  # value 0.3
    fam2 = ev.family_evidence(sc, y2, means, w)
    assert fam2["log_evidence"] > float(sc.log_density(y2 - m)) + 10
    lo, hi = ev.credible_interval(values, fam2["posterior"], 0.95)
    assert lo <= 0.3 <= hi and hi - lo < 0.2


def test_credible_intervals_pool_repeated_values():
    v = np.array([0.0, 0.0, 1.0, 1.0, 2.0, 2.0])
    p = np.array([0.01, 0.01, 0.4, 0.5, 0.04, 0.04])
    assert ev.credible_interval(v, p, 0.9) == [1.0, 2.0]
    assert ev.credible_interval([3.0, 3.0], [0.5, 0.5]) is None
    assert ev.degrees_of_freedom(3) == ev.MIN_DOF and ev.degrees_of_freedom(3, 4) == 6.0
    assert ev.force_factor_prior_sd(0.0) == ev.MIN_FORCE_FACTOR_SD
