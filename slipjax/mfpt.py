"""Metastability on stochastic ground: the mean first-passage time (Byl & Tedrake, IJRR 2009).

The ground model is docs/model.md#stochastic-ground: at each apex the ground ahead changes by ``dh``, drawn i.i.d.
per stride (Gaussian with standard deviation ``sigma``, or uniform on ``[-a, a]``), and the
stride lands, stands and lifts off on flat ground at the new height. The apex state
measured above the current foothold, with the controller's memory, is then a Markov state:
``z = (h, vx, xbar, dE_plus[, ts_prev])`` of :mod:`slipjax.stability`, and one stride is
:func:`slipjax.stability.return_map` with ``dh``.

- :func:`monte_carlo`: direct simulation of many runs, in blocks of strides that carry the
  state (controller memory included) from block to block; runs that have failed are
  dropped between blocks. Gives each run's failing stride (the survival curve) and the
  MFPT estimate with a confidence interval (censored exponential likelihood).
- :func:`markov_chain` / :func:`mfpt` (:func:`mfpt_map`, :func:`mfpt_dataset` for a batch): Byl & Tedrake's chain. A grid of apex states (a box
  around the configuration's flat-ground fixed point, sized from a short Monte Carlo run),
  from every grid state its surviving interval of ``dh`` (:func:`survival_interval`) and
  one-stride maps onto Gauss-Legendre nodes in the CDF on it, each landing state spread
  onto the grid by multilinear (barycentric) weights (rows sum to 1 with the absorbing
  states), and two absorbing states: failure, and a landing outside the grid ("escaped",
  counted as failure and reported). From the transient block ``Q``: the MFPT from every
  grid state, ``(I - Q) m = 1`` (GMRES), the metastable escape rate ``1 - lambda_1``
  (``lambda_1`` the largest eigenvalue of ``Q``, the second of the whole chain), and the
  MFPT and escaped fraction from the fixed point (multilinear interpolation of ``m``).

**Accuracy** (``benchmarks/mfpt.py``, README's table): on Gaussian ground, where the MFPT
lies between 20 and 2000 strides, the chain at the default grid and quadrature is within
10 % of 4096 x 2000-stride Monte Carlo at the configurations measured. On uniform ground
(a run fails only after wandering into a small region) the result moves with the probe's
box, 0.67-1.06 of Monte Carlo: use :func:`monte_carlo` there. Where ``escaped`` is near 1
the MFPT is a lower bound (the time to leave the grid).

Convention: the MFPT counts strides up to and including the one that fails (``m = 1 + Q m``),
so it is the expected ``fail_stride`` of a run started at the fixed point.

scipy (``scipy.sparse``, ``scipy.stats``) does the sparse solves, the eigenvalue and the
chi-square quantiles: a well-kept library doing what hand-written code would do worse.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import edge, stability
from .params import INT_FIELDS, Params, SimConfig, impulse_for, validate
from .runner import float_dtype
from .terrain import check_ground, draw_steps

DEFAULT_GRID = (27, 17, 9, 1)
"""Grid points along the principal axes of the visited states (:class:`Frame`), by
decreasing spread (see the convergence table in README)."""
DEFAULT_INTERP = "cubic"
"""How a landing state is spread onto the grid (:func:`corner_weights`): 'cubic'
(Catmull-Rom, third order) or 'linear' (multilinear). Multilinear spreading diffuses the
chain (a landing state's mass is smeared over its cell every stride), which on uniform
ground, where a run fails only after it wanders into a small region, halved the MFPT."""
INTERPS = ("cubic", "linear")
DEFAULT_ORDER = 8
"""Transition nodes of ``dh`` on each state's surviving interval (:func:`chain_rows`)."""
DEFAULT_SCAN = 6
"""Nodes of the ground's quadrature that find each state's surviving interval."""
DEFAULT_BISECT = 6
"""Bisections of each end of the surviving interval (in the log of the tail mass)."""
DEFAULT_MARGIN = 0.1
"""The box is the probe's visited range widened by this fraction of it on each side."""
DEFAULT_PROBE = (128, 300)
"""Runs x strides of the probe that sizes the box (:func:`markov_chain`)."""
TAIL = 1e-16
"""The tail mass at which a surviving interval's bisection stops looking."""


class Ground(NamedTuple):
    """Stochastic ground per stride (docs/model.md#stochastic-ground): ``dist`` 'gauss' (``scale`` = sigma [m]) or
    'uniform' (``scale`` = a [m], ``dh`` on ``[-a, a]``)."""

    dist: str = "gauss"
    scale: float = 0.02

    def check(self) -> "Ground":
        """Itself, checked (the distribution's name; ``0 < scale <= 1 m``, the ranges of
        :func:`slipjax.terrain.check_ground`)."""
        check_ground(self.dist, self.scale)
        return self

    def draw(self, rng: np.random.Generator, shape) -> np.ndarray:
        """i.i.d. ground changes [m] of the given shape (:func:`slipjax.terrain.draw_steps`,
        the one draw of stochastic ground (docs/model.md#stochastic-ground))."""
        return draw_steps(rng, self.dist, self.scale, shape)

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

    def log_cdf(self, dh):
        """``log F(dh)``, the log of the mass below ``dh``."""
        from scipy.special import log_ndtr

        dh = np.asarray(dh, float)
        if self.dist == "gauss":
            return log_ndtr(dh / self.scale)
        with np.errstate(divide="ignore"):
            return np.log(np.clip((dh / self.scale + 1.0) / 2.0, 0.0, 1.0))

    def log_cdf_inv(self, t):
        """The ``dh`` with ``log F(dh) = t`` (``t <= 0``)."""
        from scipy.special import ndtri_exp

        t = np.minimum(np.asarray(t, float), 0.0)
        if self.dist == "gauss":
            return self.scale * ndtri_exp(t)
        return self.scale * (2.0 * np.exp(t) - 1.0)

    def ppf(self, u):
        """The ``dh`` with ``F(dh) = u``."""
        from scipy.special import ndtri

        u = np.clip(np.asarray(u, float), 0.0, 1.0)
        if self.dist == "gauss":
            return self.scale * ndtri(np.clip(u, TAIL, 1.0 - TAIL))
        return self.scale * (2.0 * u - 1.0)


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


def _rows(params: Params, index: np.ndarray, n_robots: int) -> Params:
    """``params`` of one robot (scalar leaves) or one per robot (leaves of ``n_robots``,
    e.g. one per state) taken at ``index``."""
    def take(v):
        v = np.asarray(v)
        return v if v.ndim == 0 else v[index] if len(v) == n_robots else v
    return Params(*(take(v) for v in params))


def one_stride(params: Params, z: np.ndarray, dh: np.ndarray, cfg: SimConfig = SimConfig(),
               measured: bool = False, progress=None):
    """One stride from each state ``z[i]`` (rows) onto ground ``dh[i]`` higher, for
    parameters ``params`` (one robot, or one per row). Returns ``(z', ok)`` NumPy arrays;
    the rows run as compiled batches of :data:`slipjax.edge.LANES` per device."""
    n = len(z)
    p = _batched(params, n)
    n_dev = _devices()
    fn = edge.compiled(_map_one, (impulse_for(params, cfg), bool(measured)), 0, n_dev)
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
    fn = edge.compiled(_block_one, (impulse_for(params, cfg), bool(measured)), 0, n_dev)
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
        """Frame coordinates ``u`` of apex states ``z`` (rows)."""
        return ((np.asarray(z, float) - self.center) / self.scale) @ self.V

    def to_z(self, u):
        """Apex states ``z`` of frame coordinates ``u`` (rows): the inverse of :meth:`to_u`."""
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


def corner_weights(axes, z: np.ndarray, cubic: bool = False):
    """Interpolation weights of points ``z`` (rows) on the box grid ``axes`` (uniformly
    spaced): ``(index (n, c), weight (n, c), inside (n,))``, raveled C-order grid indices;
    an axis of one point holds its value for every z. Rows outside the box get ``inside``
    False. Multilinear (``c = 2^d``, weights >= 0), or with ``cubic`` Catmull-Rom along each
    axis of 4 or more points (``c = 4^d``; third-order accurate, weights can be negative;
    the cells at an axis's ends fall back to linear). Both reproduce affine functions
    and sum to 1."""
    n, d = z.shape
    taps, inside = [], np.ones(n, bool)
    for g in axes:
        if len(g) == 1:
            taps.append((np.zeros((n, 1), int), np.ones((n, 1))))
            continue
        x = z[:, len(taps)]
        inside &= (x >= g[0]) & (x <= g[-1])
        i = np.clip(np.searchsorted(g, x, side="right") - 1, 0, len(g) - 2)
        t = np.clip((x - g[i]) / (g[i + 1] - g[i]), 0.0, 1.0)
        if not cubic or len(g) < 4:
            taps.append((np.stack([i, i + 1], 1), np.stack([1.0 - t, t], 1)))
            continue
        t2, t3 = t * t, t * t * t
        w = np.stack([(-t3 + 2 * t2 - t) / 2, (3 * t3 - 5 * t2 + 2) / 2,
                      (-3 * t3 + 4 * t2 + t) / 2, (t3 - t2) / 2], 1)
        edge_cell = (i == 0) | (i == len(g) - 2)
        w = np.where(edge_cell[:, None], np.stack([0 * t, 1.0 - t, t, 0 * t], 1), w)
        taps.append((np.clip(np.stack([i - 1, i, i + 1, i + 2], 1), 0, len(g) - 1), w))
    shape = tuple(len(g) for g in axes)
    idx, wts = [], []
    for corner in np.ndindex(*(t[0].shape[1] for t in taps)):
        ii = tuple(taps[j][0][:, c] for j, c in enumerate(corner))
        w = np.ones(n)
        for j, c in enumerate(corner):
            w = w * taps[j][1][:, c]
        idx.append(np.ravel_multi_index(ii, shape))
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


def survival_interval(params: Params, z: np.ndarray, ground: Ground, scan: int = DEFAULT_SCAN,
                      bisect: int = DEFAULT_BISECT, cfg: SimConfig = SimConfig(),
                      measured: bool = False):
    """The ground changes a stride from each state ``z[i]`` survives, as an interval of
    the distribution's CDF ``(u_lo, u_hi)`` (the stride fails for ``dh`` below
    ``F^-1(u_lo)`` or above ``F^-1(u_hi)``).

    A stride fails at a threshold of ``dh`` (too high a step up stubs the foot or stalls
    the stance, too deep a step down falls or bounces back), so a quadrature of ``dh``
    alone would count the failing mass in lumps of node weights. Here ``scan`` nodes of
    the ground's own quadrature find the surviving nodes; each end of the surviving run
    is then bisected ``bisect`` times between its last surviving node and the next
    failing one (or the distribution's end, a tail of 1e-16), in the logarithm of the
    tail probability, so that the failing mass is known to a relative precision that
    does not depend on how small it is. ``params``: one robot or one per row. A state
    whose every scan node fails gets the empty interval ``(0.5, 0.5)``."""
    n = len(z)
    nodes, _ = ground.quadrature(scan)
    _, ok = one_stride(_rows(params, np.repeat(np.arange(n), scan), n), np.repeat(z, scan, 0),
                       np.tile(nodes, n), cfg, measured)
    ok = ok.reshape(n, scan)
    alive = ok.any(axis=1)
    first = np.where(alive, ok.argmax(axis=1), 0)
    last = np.where(alive, scan - 1 - ok[:, ::-1].argmax(axis=1), scan - 1)
    t_end = np.log(TAIL)
    # lower end in t = log F(dh); upper end in t = log F(-dh) = log(1 - F(dh)) (symmetric)
    lo_ok, lo_bad = ground.log_cdf(nodes[first]), np.where(
        first > 0, ground.log_cdf(nodes[np.maximum(first - 1, 0)]), t_end)
    hi_ok, hi_bad = ground.log_cdf(-nodes[last]), np.where(
        last < scan - 1, ground.log_cdf(-nodes[np.minimum(last + 1, scan - 1)]), t_end)
    p2 = _rows(params, np.repeat(np.arange(n), 2), n)
    z2 = np.repeat(z, 2, 0)
    for _ in range(int(bisect)):
        lo_mid, hi_mid = 0.5 * (lo_ok + lo_bad), 0.5 * (hi_ok + hi_bad)
        dh = np.stack([ground.log_cdf_inv(lo_mid), -ground.log_cdf_inv(hi_mid)], 1).ravel()
        _, ok2 = one_stride(p2, z2, dh, cfg, measured)
        ok2 = ok2.reshape(n, 2)
        lo_ok, lo_bad = np.where(ok2[:, 0], lo_mid, lo_ok), np.where(ok2[:, 0], lo_bad, lo_mid)
        hi_ok, hi_bad = np.where(ok2[:, 1], hi_mid, hi_ok), np.where(ok2[:, 1], hi_bad, hi_mid)
    u_lo = np.exp(0.5 * (lo_ok + lo_bad))
    u_hi = 1.0 - np.exp(0.5 * (hi_ok + hi_bad))
    bad = ~alive | (u_hi <= u_lo)
    return np.where(bad, 0.5, u_lo), np.where(bad, 0.5, u_hi)


def transition_nodes(u_lo: np.ndarray, u_hi: np.ndarray, ground: Ground, order: int):
    """``order`` Gauss-Legendre nodes in the CDF on each surviving interval: ``(dh, w)``
    of shape ``(n, order)``, the weights summing to the surviving mass ``u_hi - u_lo``."""
    x, w = np.polynomial.legendre.leggauss(int(order))
    span = (u_hi - u_lo)[:, None]
    u = u_lo[:, None] + span * (x[None, :] + 1.0) / 2.0
    return ground.ppf(u), span * w[None, :] / 2.0


def chain_rows(params: Params, pts: np.ndarray, ground: Ground, order: int = DEFAULT_ORDER,
               scan: int = DEFAULT_SCAN, bisect: int = DEFAULT_BISECT,
               cfg: SimConfig = SimConfig(), measured: bool = False):
    """The one-stride maps of a chain: from every state ``pts[i]``, its surviving interval
    (:func:`survival_interval`) and ``order`` strides onto its transition nodes
    (:func:`transition_nodes`). Returns ``(z1 (n, order, d), ok (n, order), w (n, order),
    p_out (n,))``: the landing states, whether each stride survived, the nodes' weights
    and the mass outside the surviving interval."""
    n, d = pts.shape
    u_lo, u_hi = survival_interval(params, pts, ground, scan, bisect, cfg, measured)
    dh, w = transition_nodes(u_lo, u_hi, ground, order)
    z1, ok = one_stride(_rows(params, np.repeat(np.arange(n), order), n),
                        np.repeat(pts, order, 0), dh.ravel(), cfg, measured)
    return z1.reshape(n, order, d), ok.reshape(n, order), w, 1.0 - (u_hi - u_lo)


def assemble(axes, frame: Frame, pts, z1, ok, w, p_out, z_star, cubic: bool = False) -> Chain:
    """The chain from :func:`chain_rows`: each surviving landing state spread onto the
    grid by multilinear weights; failed strides and the mass outside the surviving
    interval go to failure, landings outside the box to escape."""
    from scipy import sparse

    n, k, d = z1.shape
    z1 = np.where(ok[..., None], z1, pts[:, None, :]).reshape(n * k, d)
    idx, cw, inside = corner_weights(axes, frame.to_u(z1), cubic)
    row = np.repeat(np.arange(n), k)
    ok, w = ok.ravel(), w.ravel()
    keep = ok & inside
    Q = sparse.coo_matrix(((w[:, None] * cw)[keep].ravel(),
                           (np.repeat(row[keep], cw.shape[1]), idx[keep].ravel())), shape=(n, n)).tocsr()
    fail = p_out + np.bincount(row, weights=w * ~ok, minlength=n)
    escape = np.bincount(row, weights=w * (ok & ~inside), minlength=n)
    return Chain(axes, frame, Q, fail, escape, z_star)


def box(visited: np.ndarray, z_star: np.ndarray, grid, margin: float = DEFAULT_MARGIN):
    """``(axes, frame, pts)``: the grid of one configuration from the states its probe
    run visited (the frame's box is their range widened by ``margin`` of it on each side)."""
    frame = _frame(visited, z_star)
    u = frame.to_u(visited)
    lo, hi = u.min(axis=0), u.max(axis=0)
    pad = margin * (hi - lo)
    axes = grid_axes(frame.to_u(z_star), lo - pad, hi + pad, grid)
    pts_u = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], 1)
    return axes, frame, frame.to_z(pts_u)


def default_grid(measured: bool) -> tuple:
    """:data:`DEFAULT_GRID`, with one more axis of one point (the previous stance time)
    for ``ts_mode='measured'``."""
    return DEFAULT_GRID + (1,) if measured else DEFAULT_GRID


def _check_interp(interp: str) -> str:
    if interp not in INTERPS:
        raise ValueError(f"interp={interp!r}: need one of {', '.join(INTERPS)}")
    return interp


def _check_grid(grid, measured: bool) -> tuple:
    d = stability.state_size(measured)
    if grid is None:
        return default_grid(measured)
    sizes = tuple(int(v) for v in grid)
    if len(sizes) != d or min(sizes) < 1:
        raise ValueError(f"grid={grid!r}: need {d} sizes >= 1, one per principal axis of the "
                         "state (h, vx, xbar, dE_plus" + (", ts_prev)" if measured else ")"))
    return sizes


def markov_chain(params: Params, ground: Ground, grid=None, order: int = DEFAULT_ORDER, *,
                 interp: str = DEFAULT_INTERP, **kw) -> Chain:
    """The chain of one robot (see the module docstring). ``grid``: points along each
    principal axis of the visited states (None: :func:`default_grid`), :class:`Frame`, by
    decreasing spread, whose box is the range a short Monte Carlo run visits
    (``probe_runs`` x ``probe_strides``) widened by ``margin`` of it on each side;
    ``order``, ``scan``, ``bisect``: see :func:`chain_rows`; ``interp``:
    :data:`DEFAULT_INTERP`. Keywords: ``scan``, ``bisect``, ``cfg``, ``measured``,
    ``probe_runs``, ``probe_strides``, ``margin``, ``seed``."""
    _check_interp(interp)
    axes, frame, pts, rows, z_star = _chain_parts(params, ground, grid, order, **kw)
    return assemble(axes, frame, pts, *rows, z_star, interp == "cubic")


def _chain_parts(params: Params, ground: Ground, grid=None, order: int = DEFAULT_ORDER, *,
                 scan: int = DEFAULT_SCAN, bisect: int = DEFAULT_BISECT,
                 cfg: SimConfig = SimConfig(), measured: bool | None = None,
                 probe_runs: int = DEFAULT_PROBE[0], probe_strides: int = DEFAULT_PROBE[1],
                 margin: float = DEFAULT_MARGIN, seed: int = 0):
    """``(axes, frame, pts, rows, z_star)`` of one robot's chain (:func:`markov_chain`)."""
    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    sizes = _check_grid(grid, measured)
    z_star = fixed_point(params, cfg, measured)
    if z_star is None:
        raise ValueError("no flat-ground fixed point found for these parameters")
    visited = probe_batch(_batched(params, 1), ground, z_star[None, :], probe_runs, probe_strides,
                          cfg=cfg, measured=measured, seed=seed)[0]
    axes, frame, pts = box(visited, z_star, sizes, margin)
    rows = chain_rows(params, pts, ground, order, scan, bisect, cfg, measured)
    return axes, frame, pts, rows, z_star


def _frame(visited: np.ndarray, z_star: np.ndarray) -> Frame:
    center = visited.mean(axis=0)
    scale = visited.std(axis=0)
    scale = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(center)), scale, 1.0)
    x = (visited - center) / scale
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    return Frame(center, scale, vt.T)


def solve(chain: Chain) -> MFPT:
    """MFPT from every grid state and from the fixed point, the metastable rate and the
    escaped fraction of one chain.

    The rate is ``pi . exit`` with ``pi`` the quasi-stationary distribution (the leading
    left eigenvector of ``Q``, summing to 1) and ``exit = fail + escape`` the exit
    probabilities themselves, not ``1 - lambda_1``, which loses a small rate to rounding.
    ``(I - Q) m = 1`` is solved with the leading mode deflated: with ``psi`` the leading
    right eigenvector (``pi . psi = 1``), ``m = psi / rate + (I - Q)^-1 (1 - psi)``, and
    ``1 - psi`` has no component along the slow mode, so GMRES converges in a few
    iterations whatever the MFPT (a sparse LU of the chain fills in badly; undeflated
    GMRES stalls once the MFPT passes about 1e4). The escaped fraction is solved the same
    way."""
    from scipy import sparse

    Q = chain.Q.tocsr()
    n = Q.shape[0]
    exit_ = chain.fail + chain.escape
    A = (sparse.identity(n, format="csr") - Q).tocsr()
    idx, cw, _ = corner_weights(chain.axes, chain.frame.to_u(chain.z_star[None, :]))
    pi, psi = _leading_modes(Q)
    rate = float(np.clip(pi @ exit_, 0.0, 1.0))
    slow = 1.0 / max(rate, 1e-300)

    def deflated(b):
        c = float(pi @ b)  # the component of b along psi
        return c * slow * psi + _gmres(A, b - c * psi)

    m = deflated(np.ones(n))
    u = deflated(chain.escape)
    m_star = float((cw * m[idx]).sum())
    esc_star = float((cw * u[idx]).sum())
    return MFPT(mfpt=max(m_star, 1.0), rate=rate, escaped=float(np.clip(esc_star, 0, 1)), m=m,
                exists=True)


def _gmres(A, b):
    from scipy.sparse import linalg

    if not np.any(b):
        return np.zeros_like(b)
    x, _ = linalg.gmres(A, b, rtol=1e-10, atol=0.0, restart=60, maxiter=20)
    return x


def _leading_modes(Q):
    """``(pi, psi)``: the leading left and right eigenvectors of the sub-stochastic ``Q``
    (Perron: non-negative), ``pi`` summing to 1 and ``pi . psi = 1``."""
    from scipy.sparse import linalg

    def lead(M):
        try:
            _, v = linalg.eigs(M, k=1, which="LM", maxiter=10000, tol=1e-12)
            v = np.real(v[:, 0])
        except Exception:  # noqa: BLE001 - ARPACK did not converge: power iteration
            v = np.ones(M.shape[0])
            for _ in range(5000):
                w = M @ v
                s = np.abs(w).sum()
                if s <= 0:
                    break
                v = w / s
        v = v * np.sign(v.sum() or 1.0)
        return np.maximum(v, 0.0)

    pi = lead(Q.T.tocsr())
    psi = lead(Q)
    pi = pi / max(pi.sum(), 1e-300)
    psi = psi / max(pi @ psi, 1e-300)
    return pi, psi


def mfpt(params: Params, ground: Ground, grid=None, order: int = DEFAULT_ORDER,
         **kw) -> MFPT:
    """The MFPT of one robot from its flat-ground fixed point (:func:`markov_chain`, then
    :func:`solve`; a cubic chain whose solution cannot be a mean first-passage time, as
    on too coarse a grid, is solved again with multilinear spreading)."""
    interp = _check_interp(kw.pop("interp", DEFAULT_INTERP))
    axes, frame, pts, rows, z_star = _chain_parts(params, ground, grid, order, **kw)
    return _solve_checked(axes, frame, pts, rows, z_star, interp)[1]


def _solve_checked(axes, frame, pts, rows, z_star, interp: str):
    """``(chain, solve(chain))``, falling back to multilinear spreading where a cubic
    chain's solution is implausible."""
    chain = assemble(axes, frame, pts, *rows, z_star, interp == "cubic")
    r = solve(chain)
    if interp == "cubic" and not _plausible(r):
        chain = assemble(axes, frame, pts, *rows, z_star, False)
        r = solve(chain)
    return chain, r


def _plausible(r: MFPT) -> bool:
    """Whether a solution can be a mean first-passage time (finite, at least one stride
    from the fixed point, rate and escape in range)."""
    return bool(np.isfinite(r.mfpt) and r.mfpt >= 1.0 - 1e-9 and np.all(np.isfinite(r.m))
                and 0.0 < r.rate <= 1.0 and r.escaped < 0.999)


def survival(chain: Chain, n_strides: int) -> np.ndarray:
    """The chain's survival curve from the fixed point: ``S[n]``, the probability of being
    alive after ``n`` strides, ``n = 0 .. n_strides`` (the start spread onto the grid by
    multilinear weights, then ``S[n] = p0 Q^n 1``); compare :meth:`MonteCarlo.survival`."""
    idx, cw, _ = corner_weights(chain.axes, chain.frame.to_u(chain.z_star[None, :]))
    p = np.zeros(chain.Q.shape[0])
    np.add.at(p, idx[0], cw[0])
    out = [p.sum()]
    QT = chain.Q.T.tocsr()
    for _ in range(int(n_strides)):
        p = QT @ p
        out.append(p.sum())
    return np.asarray(out)


# ----------------------------------------------------------------- maps over configurations


MAP_VARIABLES = ("mfpt", "log10_mfpt", "rate", "escaped", "has_fixed_point", "stable", "p_fail_star")
"""The variables of :func:`mfpt_map`'s dataset, one value per configuration."""


class MapSettings(NamedTuple):
    """Everything about the chain of :func:`mfpt_map` besides the parameters and ground."""

    grid: tuple | None = None  # None: default_grid of the state layout
    order: int = DEFAULT_ORDER
    scan: int = DEFAULT_SCAN
    bisect: int = DEFAULT_BISECT
    margin: float = DEFAULT_MARGIN
    interp: str = DEFAULT_INTERP
    probe_runs: int = DEFAULT_PROBE[0]
    probe_strides: int = DEFAULT_PROBE[1]
    seed: int = 0


def _path_one(p: Params, z, dhs, cfg: SimConfig, measured: bool):
    """Strides of one run from ``z`` over the ground changes ``dhs``: every apex state and
    whether the run was alive after it."""
    from jax import lax
    import jax.numpy as jnp

    def step(c, dh):
        z, alive = c
        z1, ok = stability.return_map(p, z, cfg, measured=measured, with_status=True, dh=dh)
        alive = alive & ok
        z = jnp.where(alive, z1, z)
        return (z, alive), (z, alive)

    _, (zs, alive) = lax.scan(step, (z, jnp.asarray(True)), dhs)
    return zs, alive


def probe_batch(params: Params, ground: Ground, z_star: np.ndarray, runs: int, strides: int, *,
                cfg: SimConfig = SimConfig(), measured: bool = False, seed: int = 0) -> list:
    """The states short Monte Carlo runs visit, for each robot of a batch (``params`` with
    leaves of ``len(z_star)``, ``z_star`` their fixed points): a list of ``(n_i, d)``
    arrays, each with its fixed point first. One compiled scan of ``strides`` strides
    runs every robot's ``runs`` runs together. Every robot meets the same ground (drawn
    from ``seed``), so a robot's probe does not depend on the batch it is in."""
    c, d = z_star.shape
    robot = np.repeat(np.arange(c), runs)
    p = _rows(params, robot, c)
    z0 = z_star[robot]
    dhs = np.tile(ground.draw(np.random.default_rng(seed + 7919), (runs, strides)), (c, 1))
    n_dev = _devices()
    fn = edge.compiled(_path_one, (impulse_for(params, cfg), bool(measured)), 0, n_dev)
    zs, alive = edge.map_chunks(fn, (_batched(p, c * runs), z0, dhs), c * runs, edge.LANES * n_dev)
    zs, alive = np.asarray(zs).reshape(c, runs * strides, d), np.asarray(alive).reshape(c, runs * strides)
    return [np.concatenate([z_star[i][None, :], zs[i][alive[i]]]) for i in range(c)]


def map_fingerprint(params: Params, ground: Ground, settings: MapSettings, cfg: SimConfig) -> str:
    """A hash of everything :func:`mfpt_map`'s result depends on (its checkpoint's key)."""
    from . import __version__
    from . import store
    from .runner import batch_size

    n = batch_size(params) or 1
    leaves = tuple(np.ascontiguousarray(v) for v in _batched(params, n))
    return store.digest(dict(params=store.array_digest(leaves), ground=list(ground),
                             settings={k: (list(v) if isinstance(v, tuple) else v)
                                       for k, v in settings._asdict().items()},
                             config=cfg._replace(n_strides=1)._asdict(), version=__version__,
                             dtype=float_dtype().__name__, method="mfpt_map/1"))


def mfpt_map(params: Params, ground: Ground, settings: MapSettings = MapSettings(), *,
             cfg: SimConfig = SimConfig(), measured: bool | None = None, group: int = 8,
             checkpoint: str | None = None, overwrite: bool = False,
             progress: bool = False) -> dict:
    """:func:`mfpt` of every robot of a batch (``params`` with 1-D leaves), ``group`` robots
    at a time: their fixed points (:func:`slipjax.stability.floquet_batch`), probes
    (:func:`probe_batch`) and one-stride maps (:func:`chain_rows`) run as one batch per
    group. Returns a dict of NumPy arrays named by :data:`MAP_VARIABLES`; a robot without
    a flat-ground fixed point gets ``has_fixed_point`` False, ``mfpt`` 0, ``log10_mfpt``
    -1, ``rate`` 1, ``escaped`` 0 (no NaN). ``stable``: the fixed point's spectral radius
    is below 1; where it is not, the runner leaves its steady state without any
    disturbance, the MFPT counts that divergence, and the chain's numerical diffusion
    hastens it (a 40 kg robot at k 4000 N/m, rho 1.36: chain 5.5 strides, Monte Carlo 10). ``checkpoint``: a folder that keeps each
    finished group, so that an interrupted map resumes there."""
    from . import store
    from .runner import batch_size

    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    sizes = _check_grid(settings.grid, measured)
    _check_interp(settings.interp)
    settings = settings._replace(grid=sizes)
    n = batch_size(params) or 1
    p_all = _batched(params, n)
    ckpt = store.Checkpoint(checkpoint, map_fingerprint(params, ground, settings, cfg), overwrite,
                            "slipjax.mfpt.mfpt_map", "MFPT map")
    out = {k: np.zeros(n) for k in MAP_VARIABLES}
    out["has_fixed_point"] = np.zeros(n, bool)
    out["stable"] = np.zeros(n, bool)
    bar = _bar_cfg(progress, n)
    for g0 in range(0, n, group):
        sl = slice(g0, min(n, g0 + group))
        name = f"round_{g0 // group:04d}"
        done = ckpt.load(name)
        if done is None:
            done = _map_group(_rows(p_all, np.arange(sl.start, sl.stop), n), ground, settings,
                              cfg, measured)
            ckpt.save(name, done)
        for k in MAP_VARIABLES:
            out[k][sl] = done[k]
        bar.update(sl.stop - sl.start)
    bar.close()
    return out


def _bar_cfg(show: bool, total: int):
    from .sweep import _progress

    return _progress(show, total, 0, "mfpt")


def _map_group(p: Params, ground: Ground, st: MapSettings, cfg: SimConfig, measured: bool) -> dict:
    """:func:`mfpt_map` of one group of robots (``p`` with leaves of the group's size)."""
    c = len(np.asarray(p.m))
    fl = stability.floquet_batch(p, cfg, measured=measured)
    exists = np.asarray(fl.exists, bool)
    res = dict(mfpt=np.zeros(c), log10_mfpt=np.full(c, -1.0), rate=np.ones(c), escaped=np.zeros(c),
               has_fixed_point=exists.copy(), stable=exists & (np.asarray(fl.rho, float) < 1.0),
               p_fail_star=np.ones(c))
    live = np.flatnonzero(exists)
    if live.size == 0:
        return res
    z_star = np.asarray(fl.z, float)[live]
    pl = _rows(p, live, c)
    visited = probe_batch(pl, ground, z_star, st.probe_runs, st.probe_strides, cfg=cfg,
                          measured=measured, seed=st.seed)
    boxes = [box(v, z, st.grid, st.margin) for v, z in zip(visited, z_star)]
    owner = np.concatenate([np.full(len(b[2]), i) for i, b in enumerate(boxes)])
    pts = np.concatenate([b[2] for b in boxes])
    rows = chain_rows(_rows(pl, owner, len(live)), pts, ground, st.order, st.scan, st.bisect,
                      cfg, measured)
    for i, (axes, frame, pts_i) in enumerate(boxes):
        sel = owner == i
        chain, r = _solve_checked(axes, frame, pts_i, [x[sel] for x in rows], z_star[i], st.interp)
        j = live[i]
        res["mfpt"][j] = r.mfpt
        res["log10_mfpt"][j] = np.log10(r.mfpt)
        res["rate"][j] = r.rate
        res["escaped"][j] = r.escaped
        idx, cw, _ = corner_weights(axes, frame.to_u(z_star[i][None, :]))
        res["p_fail_star"][j] = float((cw * (chain.fail + chain.escape)[idx]).sum())
    return res


def mfpt_dataset(axes: dict, params: Params, ground: Ground, settings: MapSettings = MapSettings(),
                 **kw):
    """:func:`mfpt_map` as an :class:`xarray.Dataset` with one dimension per axis of
    ``axes`` (name -> 1-D values, C order: ``params`` leaves are the raveled mesh; no
    axes: one configuration, scalar variables). Attributes: the ground, the chain's
    settings, and the units."""
    import xarray as xr

    res = mfpt_map(params, ground, settings, **kw)
    settings = settings._replace(grid=_check_grid(settings.grid, stability.layout(params)))
    shape = tuple(len(v) for v in axes.values())
    dims = tuple(axes)
    units = dict(mfpt="strides", log10_mfpt="log10 strides", rate="1/stride", escaped="1",
                 has_fixed_point="1", stable="1", p_fail_star="1")
    data = {k: xr.Variable(dims, np.asarray(res[k]).reshape(shape), attrs={"units": units[k]})
            for k in MAP_VARIABLES}
    ds = xr.Dataset(data, coords={k: (k, np.asarray(v, float)) for k, v in axes.items()})
    for k in axes:
        ds[k].attrs["units"] = _unit(k)
    name = "sigma" if ground.dist == "gauss" else "a"
    ds.attrs.update(ground=f"{'Gaussian' if ground.dist == 'gauss' else 'uniform'} {name} = "
                           f"{ground.scale:g} m", dist=ground.dist, scale=float(ground.scale),
                    grid=" ".join(map(str, settings.grid)), order=int(settings.order),
                    scan=int(settings.scan), bisect=int(settings.bisect), margin=float(settings.margin),
                    interp=settings.interp,
                    probe=f"{settings.probe_runs}x{settings.probe_strides}",
                    method="Byl & Tedrake 2009 Markov chain (slipjax.mfpt)",
                    fingerprint=map_fingerprint(params, ground, settings, kw.get("cfg", SimConfig())))
    return ds


def _unit(name: str) -> str:
    from .records import PARAM_UNITS

    return PARAM_UNITS.get(name, "")
