"""Metastability on stochastic ground: the mean first-passage time (Byl & Tedrake, IJRR 2009).

The ground model is SPEC §9: at each apex the ground ahead changes by ``dh``, drawn i.i.d.
per stride (Gaussian with standard deviation ``sigma``, or uniform on ``[-a, a]``), and the
stride lands, stands and lifts off on flat ground at the new height. The apex state
measured above the current foothold, with the controller's memory, is then a Markov state:
``z = (h, vx, xbar, dE_plus[, ts_prev])`` of :mod:`slipjax.stability`, and one stride is
:func:`slipjax.stability.return_map` with ``dh``.

- :func:`monte_carlo`: direct simulation of many runs, in blocks of strides that carry the
  state (controller memory included) from block to block; runs that have failed are
  dropped between blocks. Gives each run's failing stride (the survival curve) and the
  MFPT estimate with a confidence interval (censored exponential likelihood).
- :func:`markov_chain` / :func:`mfpt`: Byl & Tedrake's chain. A grid of apex states (a box
  around the configuration's flat-ground fixed point, sized from a short Monte Carlo run),
  one-stride maps from every grid state for every node of a quadrature of ``dh``
  (Gauss-Hermite for Gaussian ground, Gauss-Legendre for uniform), each landing state spread
  onto the grid by multilinear (barycentric) weights (rows sum to 1 with the absorbing
  states), and two absorbing states: failure, and a landing outside the grid ("escaped",
  counted as failure and reported). From the transient block ``Q``: the MFPT from every
  grid state, ``(I - Q) m = 1`` (sparse LU), the metastable escape rate ``1 - lambda_1``
  (``lambda_1`` the largest eigenvalue of ``Q``, the second of the whole chain), and the
  MFPT and escaped fraction from the fixed point (multilinear interpolation of ``m``).

**Status: a first version, not yet validated** (issue #14). At the paper's point with
Gaussian ground of sigma = 50 mm, Monte Carlo (512 runs x 500 strides) gives an MFPT of 85
strides (95 %: 78-93); the chain gives 48 at a (11, 9, 7, 3) grid with 8 nodes, 57 with
32 nodes, and 63-67 at (15, 11, 9, 5) with 16-32 nodes: it converges from below, slowly
(multilinear spreading diffuses mass towards failure), and is not yet within the issue's
25 %. Use :func:`monte_carlo` for numbers until it is.

Convention: the MFPT counts strides up to and including the one that fails (``m = 1 + Q m``),
so it is the expected ``fail_stride`` of a run started at the fixed point.

scipy (``scipy.sparse``, ``scipy.stats``) does the sparse solves, the eigenvalue and the
chi-square quantiles: a well-kept library doing what hand-written code would do worse.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import edge, stability
from .params import INT_FIELDS, Params, SimConfig, validate
from .runner import float_dtype

DISTRIBUTIONS = ("gauss", "uniform")
DEFAULT_GRID = (15, 11, 9, 5)
"""Grid points along the principal axes of the visited states (:class:`Frame`), by
decreasing spread (the best measured so far; see the module docstring)."""
DEFAULT_ORDER = 16
"""Quadrature nodes of ``dh``."""


class Ground(NamedTuple):
    """Stochastic ground per stride (SPEC §9): ``dist`` 'gauss' (``scale`` = sigma [m]) or
    'uniform' (``scale`` = a [m], ``dh`` on ``[-a, a]``)."""

    dist: str = "gauss"
    scale: float = 0.02

    def check(self) -> "Ground":
        if self.dist not in DISTRIBUTIONS:
            raise ValueError(f"ground distribution must be one of {', '.join(DISTRIBUTIONS)}; "
                             f"got {self.dist!r}")
        if not (np.isfinite(self.scale) and 0.0 < float(self.scale) <= 1.0):
            name = "sigma" if self.dist == "gauss" else "a"
            raise ValueError(f"{name}={self.scale!r} is out of range: need 0 < {name} <= 1 m")
        return self

    def draw(self, rng: np.random.Generator, shape) -> np.ndarray:
        """i.i.d. ground changes [m] of the given shape."""
        if self.dist == "gauss":
            return self.scale * rng.standard_normal(shape)
        return rng.uniform(-self.scale, self.scale, shape)

    def quadrature(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Nodes [m] and weights (summing to 1) of ``order`` points for the expectation over
        ``dh``: Gauss-Hermite (probabilists') for Gaussian ground, Gauss-Legendre for uniform."""
        if order < 1:
            raise ValueError(f"order={order} is out of range: need order >= 1")
        if self.dist == "gauss":
            x, w = np.polynomial.hermite_e.hermegauss(order)
            return self.scale * x, w / w.sum()
        x, w = np.polynomial.legendre.leggauss(order)
        return self.scale * x, w / w.sum()


# ----------------------------------------------------------------- compiled one-stride maps


def _map_one(p: Params, z, dh, cfg: SimConfig, measured: bool):
    z1, ok = stability.return_map(p, z, cfg, measured=measured, with_status=True, dh=dh)
    return z1, ok


def _block_one(p: Params, z, dhs, cfg: SimConfig, measured: bool):
    """``len(dhs)`` strides of one run from ``z``: the last state, whether it is alive,
    and how many strides it took (the failing one included)."""
    from jax import lax
    import jax.numpy as jnp

    def step(c, dh):
        z, alive, n = c
        z1, ok = stability.return_map(p, z, cfg, measured=measured, with_status=True, dh=dh)
        n = n + alive.astype(jnp.int32)
        return (jnp.where(alive & ok, z1, z), alive & ok, n), None

    (z, alive, n), _ = lax.scan(step, (z, jnp.asarray(True), jnp.int32(0)), dhs)
    return z, alive, n


def _devices() -> int:
    import jax

    return len(jax.local_devices())


def _batched(params: Params, n: int) -> Params:
    """``params`` as NumPy leaves of length ``n`` (float dtype of the session, codes int32)."""
    dt = float_dtype()
    return Params(**{k: np.broadcast_to(np.asarray(getattr(params, k)).astype(
        np.int32 if k in INT_FIELDS else dt), (n,)) for k in Params._fields})


def one_stride(params: Params, z: np.ndarray, dh: np.ndarray, cfg: SimConfig = SimConfig(),
               measured: bool = False, progress=None):
    """One stride from each state ``z[i]`` (rows) onto ground ``dh[i]`` higher, for
    parameters ``params`` (one robot, or one per row). Returns ``(z', ok)`` NumPy arrays;
    the rows run as compiled batches of :data:`slipjax.edge.LANES` per device."""
    n = len(z)
    p = _batched(params, n)
    n_dev = _devices()
    fn = edge.compiled(_map_one, (cfg, bool(measured)), 0, n_dev)
    size = edge.LANES * n_dev
    z1, ok = edge.map_chunks(fn, (p, np.asarray(z, float), np.asarray(dh, float)), n, size,
                             progress=progress)  # one call shape whatever n (one compile)
    return z1, ok


def fixed_point(params: Params, cfg: SimConfig, measured: bool):
    """The flat-ground fixed point ``z*`` of one robot (:func:`slipjax.stability.floquet_batch`,
    jitted), or None if there is none."""
    fl = stability.floquet_batch(_batched(params, 1), cfg, measured=measured)
    return np.asarray(fl.z[0], float) if bool(fl.exists[0]) else None


# ----------------------------------------------------------------- Monte Carlo


class MonteCarlo(NamedTuple):
    """Direct simulation on stochastic ground (:func:`monte_carlo`)."""

    fail_stride: np.ndarray  # (runs,) the stride that failed (1-based); n_strides + 1 if none
    n_strides: int
    mfpt: float  # strides: censored exponential MLE, total strides / failures
    ci: tuple  # 95 % interval of mfpt
    failures: int

    def survival(self) -> np.ndarray:
        """``S[n]``: the fraction of runs alive after ``n`` strides, ``n = 0 .. n_strides``."""
        n = np.arange(self.n_strides + 1)
        return (self.fail_stride[None, :] > n[:, None]).mean(axis=1)


def monte_carlo(params: Params, ground: Ground, n_runs: int = 4096, n_strides: int = 2000, *,
                seed: int = 0, block: int = 50, z0=None, cfg: SimConfig = SimConfig(),
                measured: bool | None = None, progress: bool = False) -> MonteCarlo:
    """``n_runs`` runs of one robot on stochastic ground from its flat-ground fixed point
    (or ``z0``), ``n_strides`` strides each, simulated in blocks of ``block`` strides that
    carry the Markov state; only the runs still alive go on to the next block.

    The MFPT estimate treats the first passage as exponential after the start: with ``d``
    failures among the runs and ``T`` strides taken in all (censored runs counting their
    ``n_strides``), ``T / d``, with the exact 95 % interval ``2 T / chi2(2 d)``."""

    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    if z0 is None:
        z0 = fixed_point(params, cfg, measured)
        if z0 is None:
            raise ValueError("no flat-ground fixed point found for these parameters: give z0")
    rng = np.random.default_rng(seed)
    n_dev = _devices()
    fn = edge.compiled(_block_one, (cfg, bool(measured)), 0, n_dev)
    size = edge.LANES * n_dev
    z = np.broadcast_to(np.asarray(z0, float), (n_runs, len(z0))).copy()
    alive = np.ones(n_runs, bool)
    fail = np.full(n_runs, n_strides + 1)
    done = 0
    bar = _bar(progress, n_strides)
    while done < n_strides and alive.any():
        b = min(block, n_strides - done)
        idx = np.flatnonzero(alive)
        dhs = ground.draw(rng, (n_runs, b))[idx]  # every run draws, so a run's ground
        # does not depend on which others are alive
        p = _batched(params, len(idx))
        zn, ok, taken = edge.map_chunks(fn, (p, z[idx], dhs), len(idx), size)
        z[idx] = zn
        dead = ~ok
        fail[idx[dead]] = done + taken[dead]
        alive[idx[dead]] = False
        done += b
        bar.update(b)
    bar.close()
    est, ci, d = censored_mean(fail, n_strides)
    return MonteCarlo(fail, n_strides, est, ci, d)


def censored_mean(fail_stride: np.ndarray, n_strides: int):
    """``(estimate, 95 % interval, failures)`` of the mean first-passage time from failing
    strides observed up to ``n_strides`` (``fail_stride > n_strides``: survived, censored),
    for an exponential first passage: ``T / d`` with ``T`` the strides taken in all and ``d``
    the failures; interval ``2 T / chi2_{0.975, 0.025}(2 d)`` (exact for exponential data)."""
    from scipy.stats import chi2

    fail_stride = np.asarray(fail_stride)
    d = int((fail_stride <= n_strides).sum())
    total = float(np.minimum(fail_stride, n_strides).sum())
    if d == 0:
        return float("inf"), (2 * total / chi2.ppf(0.975, 2), float("inf")), 0
    return total / d, (2 * total / chi2.ppf(0.975, 2 * d), 2 * total / chi2.ppf(0.025, 2 * d)), d


def _bar(show: bool, total: int):
    from .sweep import _progress

    return _progress(show, total, 0, "strides")


# ----------------------------------------------------------------- the Markov chain


class Frame(NamedTuple):
    """Coordinates of the chain's grid: ``u = V^T (z - center) / scale``, the principal
    axes (by decreasing spread) of the states a short Monte Carlo run visits. The visited
    set is thin in some directions (with HFC's memory it is nearly 3-D in 4): a box in
    these coordinates spends its points where the runner goes."""

    center: np.ndarray
    scale: np.ndarray
    V: np.ndarray  # (d, d), columns the principal directions

    def to_u(self, z):
        return ((np.asarray(z, float) - self.center) / self.scale) @ self.V

    def to_z(self, u):
        return self.center + (np.asarray(u, float) @ self.V.T) * self.scale


class Chain(NamedTuple):
    """Byl & Tedrake's chain of one configuration over a box grid of apex states."""

    axes: tuple  # per coordinate of the frame, its grid (1-D; length 1: held at that value)
    frame: Frame
    Q: object  # scipy.sparse CSR (N, N): transient transitions between grid states
    fail: np.ndarray  # (N,) probability of failing in the next stride
    escape: np.ndarray  # (N,) probability of landing outside the grid
    z_star: np.ndarray  # the flat-ground fixed point


class MFPT(NamedTuple):
    """:func:`mfpt` of one configuration."""

    mfpt: float  # strides, from the flat-ground fixed point (m = 1 + Q m)
    rate: float  # metastable escape rate per stride, 1 - lambda_1(Q)
    escaped: float  # fraction of the absorbed mass (from the fixed point) that left the grid
    m: np.ndarray  # MFPT from every grid state (axes' C order)
    exists: bool  # a fixed point was found (else everything is 0)


def corner_weights(axes, z: np.ndarray):
    """Multilinear (barycentric) weights of points ``z`` (rows) on the box grid ``axes``:
    ``(index (n, 2^d), weight (n, 2^d), inside (n,))``, raveled C-order grid indices; an axis
    of one point holds its value for every z. Rows outside the box get ``inside`` False."""
    n, d = z.shape
    lo_idx, frac, inside = [], [], np.ones(n, bool)
    for j, g in enumerate(axes):
        if len(g) == 1:
            lo_idx.append(np.zeros(n, int))
            frac.append(np.zeros(n))
            continue
        x = z[:, j]
        inside &= (x >= g[0]) & (x <= g[-1])
        i = np.clip(np.searchsorted(g, x, side="right") - 1, 0, len(g) - 2)
        lo_idx.append(i)
        frac.append(np.clip((x - g[i]) / (g[i + 1] - g[i]), 0.0, 1.0))
    shape = tuple(len(g) for g in axes)
    idx, wts = [], []
    for corner in np.ndindex(*(2 if len(g) > 1 else 1 for g in axes)):
        ii = [lo_idx[j] + corner[j] for j in range(d)]
        w = np.ones(n)
        for j in range(d):
            if len(axes[j]) > 1:
                w = w * (frac[j] if corner[j] else 1.0 - frac[j])
        idx.append(np.ravel_multi_index(tuple(ii), shape))
        wts.append(w)
    return np.stack(idx, 1), np.stack(wts, 1), inside


def grid_axes(u_star: np.ndarray, lo: np.ndarray, hi: np.ndarray, sizes) -> tuple:
    """The box grid: per coordinate ``sizes[j]`` points from ``lo[j]`` to ``hi[j]``; a
    coordinate of size 1 (or of no spread) is held at the fixed point's value."""
    out = []
    for j, n in enumerate(sizes):
        if n <= 1 or not hi[j] - lo[j] > 1e-9:
            out.append(np.asarray([u_star[j]]))
        else:
            out.append(np.linspace(lo[j], hi[j], int(n)))
    return tuple(out)


def markov_chain(params: Params, ground: Ground, grid=DEFAULT_GRID, order: int = DEFAULT_ORDER, *,
                 cfg: SimConfig = SimConfig(), measured: bool | None = None,
                 probe_runs: int = 256, probe_strides: int = 300, margin: float = 0.5,
                 seed: int = 0) -> Chain:
    """The chain of one robot (see the module docstring). ``grid``: points along each
    principal axis of the visited states (:class:`Frame`, by decreasing spread), whose box
    is the range a short Monte Carlo run visits (``probe_runs`` x ``probe_strides``)
    widened by ``margin`` of it on each side."""
    from scipy import sparse

    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    d = stability.state_size(measured)
    sizes = tuple(int(v) for v in grid)
    if len(sizes) != d or min(sizes) < 1:
        raise ValueError(f"grid={grid!r}: need {d} sizes >= 1, one per principal axis of the "
                         "state (h, vx, xbar, dE_plus" + (", ts_prev)" if measured else ")"))
    z_star = fixed_point(params, cfg, measured)
    if z_star is None:
        raise ValueError("no flat-ground fixed point found for these parameters")
    visited = _probe(params, ground, z_star, probe_runs, probe_strides, cfg, measured, seed)
    frame = _frame(visited, z_star)
    u = frame.to_u(visited)
    lo, hi = u.min(axis=0), u.max(axis=0)
    pad = margin * (hi - lo)
    axes = grid_axes(frame.to_u(z_star), lo - pad, hi + pad, sizes)
    pts_u = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], 1)
    pts = frame.to_z(pts_u)
    nodes, weights = ground.quadrature(order)
    n = len(pts)
    zz = np.repeat(pts, len(nodes), axis=0)
    dh = np.tile(nodes, n)
    z1, ok = one_stride(params, zz, dh, cfg, measured)
    w = np.tile(weights, n)
    idx, cw, inside = corner_weights(axes, frame.to_u(np.where(ok[:, None], z1, pts[0])))
    row = np.repeat(np.arange(n), len(nodes))
    keep = ok & inside
    Q = sparse.coo_matrix(((w[:, None] * cw)[keep].ravel(),
                           (np.repeat(row[keep], cw.shape[1]), idx[keep].ravel())), shape=(n, n)).tocsr()
    fail = np.bincount(row, weights=w * ~ok, minlength=n)
    escape = np.bincount(row, weights=w * (ok & ~inside), minlength=n)
    return Chain(axes, frame, Q, fail, escape, z_star)


def _frame(visited: np.ndarray, z_star: np.ndarray) -> Frame:
    center = visited.mean(axis=0)
    scale = visited.std(axis=0)
    scale = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(center)), scale, 1.0)
    x = (visited - center) / scale
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    return Frame(center, scale, vt.T)


def _probe(params, ground, z_star, runs, strides, cfg, measured, seed):
    """The states a short Monte Carlo run visits (rows; the fixed point first)."""
    rng = np.random.default_rng(seed + 7919)
    z = np.broadcast_to(z_star, (runs, len(z_star))).copy()
    out = [z_star[None, :]]
    alive = np.ones(runs, bool)
    for _ in range(strides):
        z1, ok = one_stride(params, z, ground.draw(rng, runs), cfg, measured)
        alive &= ok
        if not alive.any():
            break
        out.append(z1[alive])
        z = np.where(alive[:, None], z1, z)
    return np.concatenate(out)


def solve(chain: Chain) -> MFPT:
    """MFPT from every grid state and from the fixed point, the metastable rate and the
    escaped fraction of one chain."""
    from scipy import sparse
    from scipy.sparse import linalg

    n = chain.Q.shape[0]
    A = (sparse.identity(n, format="csc") - chain.Q.tocsc())
    lu = linalg.splu(A)
    m = lu.solve(np.ones(n))
    u = lu.solve(chain.escape)  # probability of ending by escape, from each state
    idx, cw, inside = corner_weights(chain.axes, chain.frame.to_u(chain.z_star[None, :]))
    m_star = float((cw * m[idx]).sum())
    esc_star = float((cw * u[idx]).sum())
    try:
        lam = linalg.eigs(chain.Q, k=1, which="LM", return_eigenvectors=False, maxiter=5000)
        lam1 = float(np.abs(lam[0]))
    except Exception:  # noqa: BLE001 - ARPACK did not converge: power iteration instead
        v = np.ones(n) / n
        lam1 = 0.0
        for _ in range(2000):
            w = chain.Q.T @ v
            lam1 = float(w.sum())
            if lam1 <= 0:
                break
            v = w / lam1
    return MFPT(mfpt=m_star, rate=max(0.0, 1.0 - lam1), escaped=esc_star, m=m, exists=True)


def mfpt(params: Params, ground: Ground, grid=DEFAULT_GRID, order: int = DEFAULT_ORDER,
         **kw) -> MFPT:
    """The MFPT of one robot from its flat-ground fixed point (:func:`markov_chain`, then
    :func:`solve`)."""
    return solve(markov_chain(params, ground, grid, order, **kw))
