"""Metastability on stochastic ground: the mean first-passage time (Byl & Tedrake, IJRR 2009).

The ground model is docs/model.md#stochastic-ground: at each apex the ground ahead changes by ``dh``, drawn i.i.d.
per stride (Gaussian with standard deviation ``sigma``, or uniform on ``[-a, a]``;
:class:`slipjax.model.ground.Ground`), and the stride lands, stands and lifts off on flat
ground at the new height. The apex state measured above the current foothold, with the
controller's memory, is then a Markov state: ``z = (h, vx, xbar, dE_plus[, ts_prev])`` of
:mod:`slipjax.analyses.stability`, and one stride is :func:`slipjax.analyses.stability.return_map` with ``dh``.

- :func:`monte_carlo`: direct simulation of many runs, in blocks of strides that carry the
  state (controller memory included) from block to block; runs that have failed are
  dropped between blocks. Gives each run's failing stride (the survival curve) and the
  MFPT estimate with a confidence interval (censored exponential likelihood).
- :func:`markov_chain` / :func:`mfpt` (:func:`mfpt_map`, :func:`mfpt_dataset` for a batch):
  the chain on a mesh of apex states grown by reachability from the flat-ground fixed
  point (Saglam & Byl, RSS 2014; :mod:`slipjax.analyses.mesh`): closed by construction, failure
  absorbing, the ground's tails in log space. Results: the MFPT from the fixed point, the
  escape rate, ``tail_mass`` (the probability that a run ends in the mass beyond the quadrature's range
  rather than by failing), ``never_fails``
  (bounded ground whose reachable set holds no failing stride: MFPT ``inf``) and
  ``resolved`` (False: the MFPT is a lower bound).

**Accuracy** (``benchmarks/mfpt.py``, its table against Monte Carlo and its refinement
table): see README. Convention: the MFPT counts strides up to and including the one that
fails (``m = 1 + Q m``), so it is the expected ``fail_stride`` of a run started at the
fixed point.

scipy (``scipy.sparse``, ``scipy.spatial``, ``scipy.stats``, ``scipy.special``) does the
sparse solves, the eigenvectors, the nearest-node queries, the chi-square quantiles and
the ground's log tails.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..engine import edge
from . import stability
from ..model.ground import Ground
from .mesh import (DEFAULT_ORDER, DEFAULT_THRESHOLD, Mesh, MeshSettings, Result, check_chain_field, grow,
                   solve, strides, survival, take)
from ..model.params import CHOICES, INT_FIELDS, Params, SimConfig, impulse_for, validate
from ..engine.runner import as_host, batch_size, float_dtype

__all__ = ["Ground", "MonteCarlo", "monte_carlo", "censored_mean", "one_stride", "fixed_point",
           "markov_chain", "solve", "mfpt", "survival", "mfpt_map", "mfpt_dataset", "MapSettings",
           "MAP_VARIABLES", "map_fingerprint", "Mesh", "MeshSettings", "Result", "DEFAULT_ORDER",
           "DEFAULT_THRESHOLD"]

MapSettings = MeshSettings
"""The mesh settings of :func:`mfpt_map` (:class:`slipjax.analyses.mesh.MeshSettings`)."""


def one_stride(params: Params, z: np.ndarray, dh: np.ndarray, cfg: SimConfig = SimConfig(),
               measured: bool = False, progress=None):
    """One stride from each state ``z[i]`` (rows) onto ground ``dh[i]`` higher, for
    parameters ``params`` (one robot, or one per row). Returns ``(z', ok)`` NumPy arrays
    (:func:`slipjax.analyses.mesh.strides`)."""
    return strides(params, z, dh, cfg, measured, progress)


def fixed_point(params: Params, cfg: SimConfig, measured: bool):
    """The flat-ground fixed point ``z*`` of one robot (:func:`slipjax.analyses.stability.floquet_batch`,
    jitted), or None if there is none."""
    fl = stability.floquet_batch(as_host(params, 1), cfg, measured=measured)
    return np.asarray(fl.z[0], float) if bool(fl.exists[0]) else None


# ----------------------------------------------------------------- Monte Carlo


def _block_one(p: Params, z, dhs, scale, cfg: SimConfig, measured: bool, dist: str):
    """``len(dhs)`` strides of one run from ``z`` on ground ``dist`` of ``scale`` [m]: the
    last state, whether it is alive, how many strides it took (the failing one included),
    the stub probabilities ``1 - F(c)`` of the strides it took, summed (the hazard), and
    how many of its failures were not stubs (0 or 1)."""
    from jax import lax
    import jax.numpy as jnp

    from ..model.stance import batched_like
    from .survival import foot_clearance

    ground = Ground(dist, scale)

    def step(c, dh):
        z, alive, n, hz, other = c
        clear = foot_clearance(p, stability.apex_of(p, z, measured))
        z1, ok = stability.return_map(p, z, cfg, measured=measured, with_status=True, dh=dh)
        n = n + alive.astype(jnp.int32)
        hz = hz + jnp.where(alive, ground.sf(clear), 0.0)
        other = other + (alive & ~ok & (dh <= clear)).astype(jnp.int32)
        return (jnp.where(alive & ok, z1, z), alive & ok, n, hz, other), None

    # the counters start batched like the state, so that JAX batches the body once
    # (docs/performance.md, "Scan bodies batched once")
    c0 = (z,) + batched_like((jnp.asarray(True), jnp.int32(0), jnp.zeros((), z.dtype), jnp.int32(0)), z[0])
    (z, alive, n, hz, other), _ = lax.scan(step, c0, dhs)
    return z, alive, n, hz, other


class MonteCarlo(NamedTuple):
    """Direct simulation on stochastic ground (:func:`monte_carlo`)."""

    fail_stride: np.ndarray  # (runs,) the stride that failed (1-based); n_strides + 1 if none
    n_strides: int
    mfpt: float  # strides: censored exponential MLE, total strides / failures
    ci: tuple  # 95 % interval of mfpt
    failures: int
    mfpt_hazard: float = float("nan")  # strides: total strides / (summed stub hazard + other failures)
    ci_hazard: tuple = (float("nan"), float("nan"))  # its 95 % interval (hazard_mean; nan: not computed)

    def survival(self) -> np.ndarray:
        """``S[n]``: the fraction of runs alive after ``n`` strides, ``n = 0 .. n_strides``."""
        n = np.arange(self.n_strides + 1)
        return (self.fail_stride[None, :] > n[:, None]).mean(axis=1)


def monte_carlo(params: Params, ground: Ground, n_runs: int = 4096, n_strides: int = 2000, *,
                seed: int = 0, block: int = 50, z0=None, cfg: SimConfig = SimConfig(),
                measured: bool | None = None, progress: bool = False) -> MonteCarlo:
    """``n_runs`` runs of one robot on stochastic ground from its flat-ground fixed point
    (or ``z0``), ``n_strides`` strides each, simulated in blocks of ``block`` strides that
    carry the Markov state; only the runs still alive go on to the next block (calls of
    :data:`slipjax.engine.edge.LANES` runs, on the local devices in turn).

    The MFPT estimate treats the first passage as exponential after the start: with ``d``
    failures among the runs and ``T`` strides taken in all (censored runs counting their
    ``n_strides``), ``T / d``, with the exact 95 % interval ``2 T / chi2(2 d)``. The
    hazard estimate ``mfpt_hazard`` (:func:`hazard_mean`) has ``d`` replaced by the runs'
    summed stub probabilities, from the same runs."""

    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    if z0 is None:
        z0 = fixed_point(params, cfg, measured)
        if z0 is None:
            raise ValueError("no flat-ground fixed point found for these parameters: give z0")
    rng = np.random.default_rng(seed)
    fn = edge.spread(_block_one, (impulse_for(params, cfg), bool(measured), ground.dist), len(_local_devices()),
                     values=True)
    z = np.broadcast_to(np.asarray(z0, float), (n_runs, len(z0))).copy()
    alive = np.ones(n_runs, bool)
    fail = np.full(n_runs, n_strides + 1)
    hazard = np.zeros(n_runs)
    done = 0
    bar = _bar(progress, n_strides, "strides")
    while done < n_strides and alive.any():
        b = min(block, n_strides - done)
        idx = np.flatnonzero(alive)
        dhs = ground.draw(rng, (n_runs, b))[idx]  # every run draws, so a run's ground
        # does not depend on which others are alive
        p = as_host(params, len(idx))
        scale = np.full(len(idx), float(ground.scale))
        zn, ok, taken, hz, other = edge.map_chunks(fn, (p, z[idx], dhs, scale), len(idx), edge.LANES)
        z[idx] = zn
        hazard[idx] += hz + other
        dead = ~ok
        fail[idx[dead]] = done + taken[dead]
        alive[idx[dead]] = False
        done += b
        bar.update(b)
    bar.close()
    est, ci, d = censored_mean(fail, n_strides)
    est_h, ci_h = hazard_mean(fail, n_strides, hazard)
    return MonteCarlo(fail, n_strides, est, ci, d, est_h, ci_h)


def hazard_mean(fail_stride: np.ndarray, n_strides: int, hazard: np.ndarray):
    """``(estimate, 95 % interval)`` of the mean first-passage time from the same runs as
    :func:`censored_mean`, with each run's failures (0 or 1) replaced by ``hazard``: the
    stub probabilities ``1 - F(c)`` of the strides it took, summed, plus its failures of
    other kinds. A run's stub at stride ``n`` has probability ``1 - F(c_n)`` given its past,
    so the sum has the failures' expectation (their compensator), and its variance is far
    smaller where failures are rare: a stub needs the clearance below the ground's reach,
    which many more strides come near than fail (conditional Monte Carlo). ``T / D`` over
    the runs, its interval by the ratio estimator's normal approximation; where no run
    came near a failure (``D = 0``), ``inf`` with the censored estimate's interval."""
    fail_stride, hazard = np.asarray(fail_stride), np.asarray(hazard, float)
    t = np.minimum(fail_stride, n_strides).astype(float)
    big_t, big_d = float(t.sum()), float(hazard.sum())
    if not big_d > 0:
        return float("inf"), censored_mean(fail_stride, n_strides)[1]
    r = big_t / big_d
    n = len(t)
    sd = np.sqrt(n / max(n - 1, 1) * float(((t - r * hazard) ** 2).sum())) / big_d
    lo_rate, hi_rate = (1 - 1.96 * sd / r) / r, (1 + 1.96 * sd / r) / r  # the interval of the rate D / T
    return r, (1 / hi_rate, 1 / lo_rate if lo_rate > 0 else float("inf"))


def _local_devices():
    import jax

    return jax.local_devices()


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


def _bar(show: bool, total: int, desc: str):
    from ..engine.progress import bar

    return bar(show, total, desc, "strides" if desc == "strides" else "cfg", smoothing=0.1)


# ----------------------------------------------------------------- one configuration's chain


def markov_chain(params: Params, ground: Ground, settings: MeshSettings = MeshSettings(), *,
                 cfg: SimConfig = SimConfig(), measured: bool | None = None) -> Mesh:
    """The chain of one robot on its mesh grown by reachability (:mod:`slipjax.analyses.mesh`)."""
    return chain_and_rho(params, ground, settings, cfg, measured)[0]


def chain_and_rho(params, ground, settings, cfg, measured):
    """``(mesh, spectral radius of the fixed point)`` of one robot."""
    params = validate(params)
    ground = ground.check()
    settings = check_settings(settings, ground)
    measured = stability.layout(params, measured)
    fl = stability.floquet_batch(as_host(params, 1), cfg, measured=measured)
    if not bool(fl.exists[0]):
        raise ValueError("no flat-ground fixed point found for these parameters")
    rho = np.asarray(fl.rho, float)
    mesh = grow(as_host(params, 1), np.asarray(fl.z, float), np.asarray(fl.jacobian, float), rho, ground,
                unstable_settings(settings) if rho[0] >= 1.0 else settings, cfg, measured)[0]
    return mesh, float(rho[0])


def unstable_settings(settings: MeshSettings) -> MeshSettings:
    """The mesh settings where the fixed point is unstable: half the threshold (UNSTABLE)."""
    return settings._replace(threshold=settings.threshold / 2)


def mfpt(params: Params, ground: Ground, settings: MeshSettings = MeshSettings(), *,
         cfg: SimConfig = SimConfig(), measured: bool | None = None) -> Result:
    """The MFPT of one robot from its flat-ground fixed point (:func:`markov_chain`, then
    :func:`slipjax.analyses.mesh.solve`), ``resolved`` False also where the fixed point is unstable
    (:data:`UNSTABLE`)."""
    mesh, rho = chain_and_rho(params, ground, settings, cfg, measured)
    r = solve(mesh)
    return r._replace(resolved=r.resolved and rho < 1.0)


UNSTABLE = """Where the flat-ground fixed point is unstable (spectral radius >= 1) the runner
leaves it without any disturbance (here, oscillating: a complex pair of multipliers),
and a coarse mesh can hold that oscillation on a cycle of nodes: at mu 0.02 s, k 3200
N/m (rho 1.05), sigma 40 mm, the chain gave 1.1e8 strides at threshold 0.5 against 38 at
0.25 and Monte Carlo's 37. Such configurations get half the threshold, and their MFPT is
flagged unresolved (not validated beyond the cases of benchmarks/mfpt.py)."""


def check_settings(settings, ground: Ground) -> MeshSettings:
    """``settings`` checked for ``ground`` (:meth:`MeshSettings.check`); ``TypeError`` for
    anything but a :class:`MeshSettings` (the box grid of earlier versions)."""
    if not isinstance(settings, MeshSettings):
        raise TypeError(f"settings must be a MeshSettings, got {type(settings).__name__} (the box "
                        "grid of earlier versions is replaced by the mesh: give a threshold)")
    return settings.check(ground)


# ----------------------------------------------------------------- maps over configurations


MAP_VARIABLES = ("mfpt", "log10_mfpt", "rate", "tail_mass", "never_fails", "resolved", "nodes",
                 "has_fixed_point", "stable", "p_fail_star")
"""The variables of :func:`mfpt_map`'s dataset, one value per configuration."""
UNITS = dict(mfpt="strides", log10_mfpt="log10 strides", rate="1/stride", tail_mass="1",
             never_fails="1", resolved="1", nodes="1", has_fixed_point="1", stable="1", p_fail_star="1")


def map_fingerprint(params: Params, ground: Ground, settings: MeshSettings, cfg: SimConfig) -> str:
    """A hash of everything :func:`mfpt_map`'s result depends on (its checkpoint's key)."""
    from .. import __version__
    from ..engine import store
    from ..engine.runner import batch_size

    n = batch_size(params) or 1
    leaves = tuple(np.ascontiguousarray(v) for v in as_host(params, n))
    return store.digest(dict(params=store.array_digest(leaves), ground=list(ground),
                             settings=settings._asdict(), config=cfg._replace(n_strides=1)._asdict(),
                             version=__version__, dtype=float_dtype().__name__, method="mfpt_mesh/2"))


def mfpt_map(params: Params, ground: Ground, settings: MeshSettings = MeshSettings(), *,
             cfg: SimConfig = SimConfig(), measured: bool | None = None, group: int = 64,
             checkpoint: str | None = None, overwrite: bool = False,
             progress: bool = False) -> dict:
    """:func:`mfpt` of every robot of a batch (``params`` with 1-D leaves), ``group`` robots
    at a time: their fixed points (:func:`slipjax.analyses.stability.floquet_batch`) and meshes
    (:func:`slipjax.analyses.mesh.grow`, every round of the group one batched call). Returns a dict
    of NumPy arrays named by :data:`MAP_VARIABLES`. A robot without a flat-ground fixed
    point gets ``has_fixed_point`` False, ``mfpt`` 0, ``log10_mfpt`` -1, ``rate`` 1,
    ``nodes`` 0 (no NaN); one that never fails, ``mfpt`` and ``log10_mfpt`` inf, ``rate``
    0. ``stable``: the fixed point's spectral radius is below 1. ``checkpoint``: a folder
    that keeps each finished group, so that an interrupted map resumes there."""
    from ..engine import store
    from ..engine.runner import batch_size

    params = validate(params)
    ground = ground.check()
    settings = check_settings(settings, ground)
    measured = stability.layout(params, measured)
    n = batch_size(params) or 1
    p_all = as_host(params, n)
    ckpt = store.Checkpoint(checkpoint, map_fingerprint(params, ground, settings, cfg), overwrite,
                            "slipjax.analyses.mfpt.mfpt_map", "MFPT map")
    out = {k: np.zeros(n) for k in MAP_VARIABLES}
    for k in ("never_fails", "resolved", "has_fixed_point", "stable"):
        out[k] = np.zeros(n, bool)
    out["nodes"] = np.zeros(n, np.int64)
    bar = _bar(progress, n, "mfpt")
    for g0 in range(0, n, group):
        sl = slice(g0, min(n, g0 + group))
        name = f"round_{g0 // group:04d}"
        done = ckpt.load(name)
        if done is None:
            done = _map_group(take(p_all, np.arange(sl.start, sl.stop), n), ground, settings, cfg, measured)
            ckpt.save(name, done)
        for k in MAP_VARIABLES:
            out[k][sl] = done[k]
        bar.update(sl.stop - sl.start)
    bar.close()
    return out


def _map_group(p: Params, ground: Ground, st: MeshSettings, cfg: SimConfig, measured: bool) -> dict:
    """:func:`mfpt_map` of one group of robots (``p`` with leaves of the group's size)."""
    c = len(np.asarray(p.m))
    fl = stability.floquet_batch(p, cfg, measured=measured)
    exists = np.asarray(fl.exists, bool)
    res = dict(mfpt=np.zeros(c), log10_mfpt=np.full(c, -1.0), rate=np.ones(c), tail_mass=np.zeros(c),
               never_fails=np.zeros(c, bool), resolved=np.zeros(c, bool), nodes=np.zeros(c, np.int64),
               has_fixed_point=exists.copy(), stable=exists & (np.asarray(fl.rho, float) < 1.0),
               p_fail_star=np.ones(c))
    live = np.flatnonzero(exists)
    if live.size == 0:
        return res
    rho = np.asarray(fl.rho, float)
    meshes = {}
    for sub, s in ((live[rho[live] < 1.0], st), (live[rho[live] >= 1.0], unstable_settings(st))):
        if sub.size:
            meshes.update(zip(sub, grow(take(p, sub, c), np.asarray(fl.z, float)[sub],
                                        np.asarray(fl.jacobian, float)[sub], rho[sub], ground, s, cfg, measured)))
    for j in live:
        m = meshes[j]
        r = solve(m)
        res["mfpt"][j] = r.mfpt
        res["log10_mfpt"][j] = np.log10(r.mfpt)
        res["rate"][j] = r.rate
        res["tail_mass"][j] = r.tail_mass
        res["never_fails"][j] = r.never_fails
        res["resolved"][j] = r.resolved and res["stable"][j]  # UNSTABLE
        res["nodes"][j] = r.nodes
        res["p_fail_star"][j] = r.p_fail_star
    return res


def mfpt_dataset(axes: dict, params: Params, ground: Ground, settings: MeshSettings = MeshSettings(),
                 **kw):
    """:func:`mfpt_map` as an :class:`xarray.Dataset` with one dimension per axis of
    ``axes`` (name -> 1-D values, C order: ``params`` leaves are the raveled mesh; no
    axes: one configuration, scalar variables). Attributes: the ground, the mesh
    settings, the configuration (``cfg``'s ``tol`` and ``dt``) and every parameter that
    is the same for all configurations (``param_<name>``; categorical ones by name); a
    parameter that varies off the axes is a variable ``param_<name>``. A single
    configuration can be reproduced from the file alone."""
    import xarray as xr

    shape = check_axes(axes, params)
    res = mfpt_map(params, ground, settings, **kw)
    settings = check_settings(settings, ground)
    cfg = kw.get("cfg", SimConfig())
    dims = tuple(axes)
    data = {k: xr.Variable(dims, np.asarray(res[k]).reshape(shape), attrs={"units": UNITS[k]})
            for k in MAP_VARIABLES}
    ds = xr.Dataset(data, coords={k: (k, np.asarray(v, float)) for k, v in axes.items()})
    for k in axes:
        ds[k].attrs["units"] = _unit(k)
    n = int(np.prod(shape)) if shape else 1
    attrs, varying = config_attrs(params, n, ground, settings, cfg, skip=tuple(axes))
    for name, v in varying.items():
        ds[f"param_{name}"] = xr.Variable(dims, v.reshape(shape), attrs={"units": _unit(name)})
    ds.attrs.update(attrs, method="Markov chain on a mesh grown by reachability (Saglam & Byl 2014; "
                                  "slipjax.analyses.mesh)",
                    fingerprint=map_fingerprint(params, ground, settings, cfg))
    return ds


def check_axes(axes: dict, params: Params) -> tuple:
    """The shape of an MFPT map's axes (name -> 1-D values), checked before anything runs:
    each name one of :data:`slipjax.analyses.mesh.CHAIN_FIELDS`, each axis 1-D and not
    empty, and as many configurations in ``params`` as the axes' product (``ValueError``
    naming the axis otherwise)."""
    for name, v in axes.items():
        check_chain_field(name, f"axis {name!r}")
        if np.ndim(v) != 1 or len(v) == 0:
            raise ValueError(f"axis {name!r} must be a 1-D sequence of at least one value; got shape {np.shape(v)}")
    shape = tuple(len(v) for v in axes.values())
    n, have = int(np.prod(shape)) if shape else 1, batch_size(params) or 1
    if n != have:
        raise ValueError(f"the axes {dict(zip(axes, shape))} make {n} configurations, but params holds {have}")
    return shape


def config_attrs(params: Params, n: int, ground: Ground, settings: MeshSettings, cfg: SimConfig,
                 skip: tuple = ()) -> tuple:
    """``(attrs, varying)``: the attributes that record a chain's configuration (every
    parameter the ``n`` configurations share as ``param_<name>``, categorical ones by
    name; the ground; the mesh settings; ``tol`` and ``dt``), and the parameters that vary
    (name -> values), leaving out ``skip``. One place for what an MFPT file records."""
    leaves = as_host(params, n)
    attrs, varying = {}, {}
    for name in Params._fields:
        v = np.asarray(getattr(leaves, name))
        if name in skip:
            continue
        if np.all(v == v[0]):
            attrs[f"param_{name}"] = (CHOICES[name][int(v[0])] if name in INT_FIELDS else float(v[0]))
        else:
            varying[name] = v
    label = "sigma" if ground.dist == "gauss" else "a"
    attrs.update(ground=f"{'Gaussian' if ground.dist == 'gauss' else 'uniform'} {label} = "
                        f"{ground.scale:g} m", dist=ground.dist, scale=float(ground.scale),
                 threshold=float(settings.threshold), order=int(settings.order),
                 threshold_unstable=float(unstable_settings(settings).threshold),
                 max_nodes=int(settings.max_nodes), bisect=int(settings.bisect), spread=settings.spread,
                 stub=settings.stub, grade=float(settings.grade),
                 tol=float(cfg.tol), dt=float(cfg.dt) if cfg.dt is not None else "auto")
    return attrs, varying


def _unit(name: str) -> str:
    from ..model.records import PARAM_UNITS

    return PARAM_UNITS.get(name, "")
