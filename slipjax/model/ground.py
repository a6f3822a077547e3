"""The ground distributions of stochastic ground, defined once (issue 22).

At each apex the ground ahead changes by ``dh``, i.i.d. per stride: Gaussian with standard
deviation ``sigma`` (``dist='gauss'``), or uniform on ``[-a, a]`` (``'uniform'``).
:class:`Ground` is that distribution: its draw (:func:`slipjax.model.terrain.draw_steps`, the one
draw every user of the ground goes through), its CDF and survival function, their
logarithms (tails in log space: ``log_ndtr``, never ``1 - Phi``) and its quantile
function. Every method takes NumPy values (host; scipy's special functions) or JAX
values (traced or not; ``jax.scipy.special``) and returns the same kind, so the Markov
chain (:mod:`slipjax.analyses.mesh`, NumPy), Monte Carlo (:mod:`slipjax.analyses.mfpt`) and the smooth
survival objective (:mod:`slipjax.analyses.survival`, JAX, differentiable) read one definition.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .records import array_module
from .terrain import check_ground, draw_steps


def _special(xp):
    if xp is np:
        from scipy import special
    else:
        from jax.scipy import special
    return special


class Ground(NamedTuple):
    """Stochastic ground per stride: ``dist`` 'gauss' (``scale`` = sigma [m]) or 'uniform'
    (``scale`` = a [m], ``dh`` on ``[-a, a]``)."""

    dist: str = "gauss"
    scale: float = 0.02

    def check(self) -> "Ground":
        """Itself, checked (the distribution's name; ``0 < scale <= 1 m``: a ``ValueError``
        naming ``sigma`` or ``a`` and the range otherwise)."""
        check_ground(self.dist, self.scale)
        return self

    @property
    def variance(self) -> float:
        """``Var dh`` [m^2]: ``sigma^2``, or ``a^2 / 3``."""
        return float(self.scale) ** 2 * (1.0 if self.dist == "gauss" else 1.0 / 3.0)

    def draw(self, rng: np.random.Generator, shape) -> np.ndarray:
        """i.i.d. ground changes [m] of the given shape (:func:`slipjax.model.terrain.draw_steps`)."""
        return draw_steps(rng, self.dist, self.scale, shape)

    def cdf(self, dh):
        """``F(dh)``, the probability that the ground rises by less than ``dh`` [m]."""
        xp = array_module(dh)
        if self.dist == "gauss":
            return _special(xp).ndtr(dh / self.scale)
        return xp.clip(0.5 * (dh / self.scale + 1.0), 0.0, 1.0)

    def sf(self, dh):
        """``1 - F(dh)``, computed directly (it keeps its relative precision when small)."""
        xp = array_module(dh)
        if self.dist == "gauss":
            return _special(xp).ndtr(-dh / self.scale)
        return xp.clip(0.5 * (1.0 - dh / self.scale), 0.0, 1.0)

    def log_cdf(self, dh):
        """``log F(dh)`` (``-inf`` where the mass is 0)."""
        xp = array_module(dh)
        if self.dist == "gauss":
            return _special(xp).log_ndtr(dh / self.scale)
        with np.errstate(divide="ignore"):
            return xp.log(self.cdf(dh))

    def log_sf(self, dh):
        """``log(1 - F(dh))`` (``-inf`` where the mass is 0)."""
        return self.log_cdf(-dh)  # both distributions are symmetric

    def ppf(self, u):
        """The ``dh`` [m] with ``F(dh) = u`` (``u`` in ``[0, 1]``; the Gaussian's ends are
        ``-inf`` and ``inf``)."""
        xp = array_module(u)
        if self.dist == "gauss":
            return self.scale * _special(xp).ndtri(u)
        return self.scale * (2.0 * xp.clip(u, 0.0, 1.0) - 1.0)

    def log_cdf_inv(self, t):
        """The ``dh`` [m] with ``log F(dh) = t`` (``t <= 0``): deep lower tails without
        rounding ``F`` to 0."""
        xp = array_module(t)
        t = xp.minimum(t, 0.0)
        if self.dist == "gauss":
            if xp is np:
                from scipy.special import ndtri_exp

                return self.scale * ndtri_exp(t)
            return self.scale * _special(xp).ndtri(xp.exp(t))
        return self.scale * (2.0 * xp.exp(t) - 1.0)

    def mass(self, lo, hi):
        """``F(hi) - F(lo)`` [NumPy], from the nearer tail of each end (no cancellation
        where both ends lie in one tail)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        upper = lo > 0  # both ends in the upper half: difference of survival functions
        m = np.where(upper, self.sf(np.where(upper, lo, 0.0)) - self.sf(np.where(upper, hi, 0.0)),
                     self.cdf(np.where(upper, 0.0, hi)) - self.cdf(np.where(upper, 0.0, lo)))
        return np.maximum(m, 0.0)

    def rule(self, lo, hi, order: int, panels: int = 48):
        """The ``order``-point Gauss rule of the ground restricted to ``[lo_i, hi_i]``
        [NumPy; rows ``i``]: ``(nodes (r, order) [m], weights (r, order))``, the weights
        summing to the interval's mass :meth:`mass`. Exact for polynomials of ``dh`` up to
        degree ``2 order - 1`` under the (truncated) distribution, with positive weights
        and nodes inside the interval.

        Uniform ground: Gauss-Legendre on the interval. Gaussian ground: the Gauss rule of
        the truncated normal by the discretised Stieltjes procedure (Gautschi 2004, 2.2):
        the measure is discretised by composite Gauss-Legendre (``panels`` panels of 12
        points on the interval in units of sigma, taken no wider than +-12 sigma), its
        recurrence coefficients found by Lanczos and the rule read off the Jacobi matrix
        (Golub-Welsch). A row with ``hi <= lo`` gets zero weights."""
        lo, hi = np.atleast_1d(np.asarray(lo, float)), np.atleast_1d(np.asarray(hi, float))
        order = int(order)
        if order < 1:
            raise ValueError(f"order={order} is out of range: need order >= 1")
        mass = self.mass(lo, hi)
        s = float(self.scale)
        if self.dist == "uniform":
            x, w = np.polynomial.legendre.leggauss(order)
            half, mid = (hi - lo)[:, None] / 2.0, (hi + lo)[:, None] / 2.0
            return mid + half * x[None, :], mass[:, None] * w[None, :] / 2.0
        a = np.clip(lo / s, -12.0, 12.0)
        b = np.clip(hi / s, -12.0, 12.0)
        b = np.maximum(b, a)
        gx, gw = np.polynomial.legendre.leggauss(12)
        edges = a[:, None] + (b - a)[:, None] * np.linspace(0.0, 1.0, panels + 1)[None, :]
        h = (edges[:, 1:] - edges[:, :-1]) / 2.0
        c = (edges[:, 1:] + edges[:, :-1]) / 2.0
        x = (c[:, :, None] + h[:, :, None] * gx[None, None, :]).reshape(len(a), -1)
        w = (h[:, :, None] * gw[None, None, :]).reshape(len(a), -1) * np.exp(-0.5 * x * x)
        nodes, weights = _lanczos_rule(x, w, order)
        tot = weights.sum(axis=1, keepdims=True)
        weights = np.where(tot > 0, weights / np.where(tot > 0, tot, 1.0), 0.0) * mass[:, None]
        return s * nodes, weights


def _lanczos_rule(x: np.ndarray, w: np.ndarray, n: int):
    """The ``n``-point Gauss rule of the discrete measures ``sum_m w[i, m] delta(x[i, m])``
    (rows ``i``), by Lanczos (orthonormal Stieltjes) and Golub-Welsch."""
    r, _ = x.shape
    tot = w.sum(axis=1)
    ok = tot > 0
    ww = np.where(ok[:, None], w / np.where(ok, tot, 1.0)[:, None], 1.0 / x.shape[1])
    q_prev = np.zeros_like(x)
    q = np.ones_like(x)
    alpha, beta = np.zeros((r, n)), np.zeros((r, n))
    for k in range(n):
        alpha[:, k] = (ww * x * q * q).sum(axis=1)
        v = (x - alpha[:, k:k + 1]) * q - (beta[:, k:k + 1] * q_prev if k else 0.0)
        if k + 1 < n:
            b = np.sqrt((ww * v * v).sum(axis=1))
            beta[:, k + 1] = b
            q_prev, q = q, v / np.where(b > 0, b, 1.0)[:, None]
    jac = np.zeros((r, n, n))
    i = np.arange(n)
    jac[:, i, i] = alpha
    jac[:, i[1:], i[:-1]] = beta[:, 1:]
    jac[:, i[:-1], i[1:]] = beta[:, 1:]
    vals, vecs = np.linalg.eigh(jac)
    weights = vecs[:, 0, :] ** 2 * np.where(ok, tot, 0.0)[:, None]
    return vals, weights
