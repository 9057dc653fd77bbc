"""Marginal likelihoods of the diagnosis' hypotheses: explicit priors, integrated over each family,
under a heavy-tailed scatter.

Pure numpy and the standard library (no Taichi, no simulation), used by
:mod:`taichi_cbr.studies.diagnosis` and :mod:`taichi_cbr.studies.pairs` (docs/diagnosis.md, section 4).

**The scatter.** A recording y (n counted depths) compared with a model's mean curve mu is

    y - mu ~ t_nu(0, Sigma),   Sigma = lambda C,

the multivariate Student t with nu degrees of freedom and scale Sigma: a Gaussian N(0, w Sigma) whose
scale w is itself uncertain (w ~ InvGamma(nu/2, nu/2)). C is the diagnosis' covariance (seed scatter
and recording noise, :func:`taichi_cbr.studies.signatures.covariance`), lambda >= 1 the inflation the
effect-free specimens (held-out or null seeds) measure, and nu the degrees of freedom behind the
scatter's level: the S seeds' level variance has S - 1, each null seed adds one (:func:`degrees_of_freedom`),
at least ``MIN_DOF`` so that the scatter has a finite variance. With 3 seeds the tails are heavy:
one specimen far from the seeds' band is not by itself proof of an effect.

**The log density** (``scipy.stats.multivariate_t``'s, written out here because the force factor's
rank-one update changes its determinant and quadratic form per curve; tests/test_evidence.py checks
it against scipy):

    ln p(r) = lnG((nu + n)/2) - lnG(nu/2) - (n/2) ln(nu pi) - (1/2) ln det Sigma - ((nu + n)/2) ln(1 + r' Sigma^-1 r / nu),

and the Gaussian's for nu = inf.

**A common force factor** a, where a candidate fits one (it stands for the re-fitted ball stiffness
and for the recorded specimen's own level), has the prior a ~ N(1, s_a^2), s_a the seeds' level
scatter (:func:`force_factor_prior_sd`); integrated out, a mean curve m gives y - m ~ t_nu(0, Sigma
+ s_a^2 m m'): a rank-one update (the matrix determinant lemma and Sherman-Morrison, no new
factorisation).

**A family** (a candidate's values theta_i on a grid, their mean curves m_i) has the evidence

    E = sum_i w_i p(y | m_i),   w_i = the prior mass of point i,

the prior over the candidate's range (:func:`grid_prior_weights`: uniform in the value, or in its
log where the range is searched in log scale; a point stands for the interval half-way to its
neighbours, the two end points for the rest of the range beyond the searched grid). The posterior
over the points, w_i p(y | m_i) / E, gives the credible interval of the value (:func:`credible_interval`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MIN_DOF", "Scatter", "degrees_of_freedom", "force_factor_prior_sd", "grid_prior_weights",
           "family_evidence", "credible_interval", "logsumexp"]

#: the fewest degrees of freedom of the scatter's t (nu > 2: a finite variance)
MIN_DOF = 3.0
#: the least prior sd of the force factor (a level scatter the seeds put at 0 is no certainty)
MIN_FORCE_FACTOR_SD = 0.02


def logsumexp(a) -> float:
    """ln sum exp(a), without overflow (``numpy.logaddexp.reduce``)."""
    a = np.asarray(a, float)
    return float(np.logaddexp.reduce(a)) if a.size else -math.inf


def degrees_of_freedom(n_seeds: int, n_null: int = 0) -> float:
    """nu of the scatter's t: the S seeds' level variance has S - 1 degrees of freedom, each null
    seed (an effect-free specimen diagnosed against the seeds) one more; at least ``MIN_DOF``."""
    return max(MIN_DOF, float(n_seeds - 1 + n_null))


def force_factor_prior_sd(level_sd: float) -> float:
    """s_a of the force factor's prior N(1, s_a^2): the seeds' level scatter (the sd of each seed's
    least-squares factor on the seeds' mean, :class:`~taichi_cbr.studies.signatures.SeedEnvelope`
    ``level_sd``), at least ``MIN_FORCE_FACTOR_SD``."""
    return max(MIN_FORCE_FACTOR_SD, float(level_sd))


class Scatter:
    """The scatter t_nu(0, Sigma), Sigma = ``inflation`` x ``cov`` (module docstring), factorised
    once, and the prior sd of the force factor (``force_factor_sd``; 0: no factor)."""

    def __init__(self, cov, inflation: float = 1.0, dof: float = math.inf, force_factor_sd: float = 0.0):
        self.sigma = np.asarray(cov, float) * float(inflation)
        self.n = self.sigma.shape[0]
        self.dof = float(dof)
        self.inflation = float(inflation)
        self.force_factor_sd = float(force_factor_sd)
        self.chol = np.linalg.cholesky(self.sigma)
        self.logdet = 2.0 * float(np.sum(np.log(np.diag(self.chol))))

    def _whiten(self, v):
        return np.linalg.solve(self.chol, np.asarray(v, float).T).T

    def _density(self, quad, logdet):
        n, nu = self.n, self.dof
        if math.isinf(nu):
            return -0.5 * n * math.log(2 * math.pi) - 0.5 * logdet - 0.5 * quad
        return (math.lgamma((nu + n) / 2) - math.lgamma(nu / 2) - 0.5 * n * math.log(nu * math.pi)
                - 0.5 * logdet - 0.5 * (nu + n) * np.log1p(quad / nu))

    def describe(self) -> dict:
        """The scatter as diagnosis.json records it."""
        return {"likelihood": "multivariate Student t" if math.isfinite(self.dof) else "Gaussian",
                "dof": self.dof if math.isfinite(self.dof) else None, "inflation": self.inflation,
                "force_factor_prior": {"mean": 1.0, "sd": self.force_factor_sd}}

    def log_density(self, residual, factor_on=None):
        """ln p of ``residual`` (n,) or of each row of (P, n); with ``factor_on`` (the mean curves the
        residuals are from, same shape), the force factor on them integrated out under its prior
        (a rank-one update of Sigma per row)."""
        b = self._whiten(residual)
        quad = np.sum(b * b, axis=-1)
        logdet = np.full(np.shape(quad), self.logdet)
        if factor_on is not None and self.force_factor_sd > 0:
            g = self._whiten(factor_on)
            s2 = self.force_factor_sd ** 2
            gg = np.sum(g * g, axis=-1)
            gb = np.sum(g * b, axis=-1)
            quad = quad - s2 * gb ** 2 / (1.0 + s2 * gg)
            logdet = logdet + np.log1p(s2 * gg)
        return self._density(quad, logdet)

    def log_density_full(self, residual, extra_cov) -> float:
        """ln p of ``residual`` under the scale Sigma + ``extra_cov`` (a prior's covariance of a
        linear correction, integrated out)."""
        s = self.sigma + np.asarray(extra_cov, float)
        chol = np.linalg.cholesky(s)
        b = np.linalg.solve(chol, np.asarray(residual, float))
        return float(self._density(float(b @ b), 2.0 * float(np.sum(np.log(np.diag(chol))))))


#: the prior mass a lab's fact puts on the range it favours (the rest stays on the remainder of the
#: candidate's range: a fact narrows the prior, it does not forbid the other values)
FACT_PRIOR_MASS = 0.9


def grid_prior_weights(points_u, range_u: tuple[float, float], favoured_u: tuple[float, float] | None = None,
                       favoured_mass: float = FACT_PRIOR_MASS) -> np.ndarray:
    """The prior mass of each point of a sorted 1-D grid ``points_u`` (the value, or its log) under
    a uniform prior on ``range_u``: each point holds the interval half-way to its neighbours, the
    end points the rest of the range beyond them (the likelihood there is taken as theirs); points
    outside the range hold 0. Sums to 1. With ``favoured_u`` (a sub-range a lab's fact favours) the
    prior is piecewise uniform: ``favoured_mass`` on the favoured range, the rest on the remainder."""
    u = np.asarray(points_u, float)
    lo, hi = float(range_u[0]), float(range_u[1])
    if u.size == 1:
        return np.ones(1)
    edges = np.concatenate([[lo], 0.5 * (u[1:] + u[:-1]), [hi]])
    edges = np.clip(edges, lo, hi)
    w = np.maximum(np.diff(edges), 0.0)
    if favoured_u is not None:
        f_lo, f_hi = max(lo, float(favoured_u[0])), min(hi, float(favoured_u[1]))
        inside = np.maximum(np.minimum(edges[1:], f_hi) - np.maximum(edges[:-1], f_lo), 0.0)
        f_len, rest_len = max(f_hi - f_lo, 0.0), max((hi - lo) - max(f_hi - f_lo, 0.0), 0.0)
        if f_len > 0 and rest_len > 0:
            w = favoured_mass * inside / f_len + (1.0 - favoured_mass) * (w - inside) / rest_len
    w[(u < lo - 1e-12) | (u > hi + 1e-12)] = 0.0
    total = w.sum()
    if total <= 0:
        return np.full(u.size, 1.0 / u.size)
    return w / total


def family_evidence(scatter: Scatter, y, means, weights, force_factor: bool = False) -> dict:
    """The evidence of a family of mean curves ``means`` (P, n) with prior masses ``weights`` (P,)
    (module docstring), the force factor integrated out where ``force_factor``. Returns
    ``{"log_evidence", "log_density" (P,), "posterior" (P,), "mode"}`` (the point of the largest
    posterior mass)."""
    y = np.asarray(y, float)
    m = np.atleast_2d(np.asarray(means, float))
    w = np.asarray(weights, float)
    lp = np.asarray(scatter.log_density(y[None, :] - m, m if force_factor else None), float)
    with np.errstate(divide="ignore"):
        lw = np.where(w > 0, np.log(np.maximum(w, 1e-300)), -np.inf)
    joint = lp + lw
    le = logsumexp(joint[np.isfinite(joint)])
    post = np.exp(joint - le)
    return {"log_evidence": le, "log_density": lp, "posterior": post, "mode": int(np.argmax(post))}


def credible_interval(values, posterior, level: float = 0.95):
    """The central ``level`` credible interval of a value from point masses ``posterior`` on
    ``values`` (repeated values pooled: the marginal of one parameter of a grid of several),
    ``[low, high]``; None with fewer than two distinct values."""
    v = np.asarray(values, float)
    p = np.asarray(posterior, float)
    keys = np.unique(v)
    if keys.size < 2:
        return None
    mass = np.array([p[v == k].sum() for k in keys])
    cdf = np.cumsum(mass) / max(mass.sum(), 1e-300)
    tail = (1.0 - level) / 2.0
    lo = keys[min(int(np.searchsorted(cdf, tail, side="left")), keys.size - 1)]
    hi = keys[min(int(np.searchsorted(cdf, 1.0 - tail, side="left")), keys.size - 1)]
    return [float(lo), float(hi)]
