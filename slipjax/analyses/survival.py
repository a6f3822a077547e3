"""Survival on stochastic ground as a smooth, differentiable objective (issue 14, part 5).

On the ground of docs/model.md#stochastic-ground every run eventually fails, and a run's failure stride is an
integer: its derivative in the gains is zero almost everywhere, so gradient descent on
"strides survived" of plain Monte Carlo runs sees nothing. This module estimates the
same quantity smoothly, by *conditional sampling on the stub boundary*.

At the apex before stride ``n`` the controller has chosen its touchdown angle ``theta``;
the foot is ``c = y - r0 cos(theta) - h_{n-1}`` above the ground it leaves, and the
stride stubs (status ``stubbed``, docs/model.md#failure) exactly when the ground rises by
``dh_n >= c``. So the stride's stub probability given the apex is the ground's tail
mass ``1 - F(c)`` (:func:`stub_hazard`), a smooth function of the state and the gains.
Each stride then draws ``dh_n`` from the ground *conditioned on not stubbing*,
``dh_n = F^-1(u_n F(c))`` with ``u_n ~ U(0, 1)`` (:func:`conditioned_step`; smooth in
``c``), and the run carries its probability of having survived so far,
``S_n = S_{n-1} F(c_n) ok_n`` (``ok_n``: the stride did not fail otherwise). ``S_n`` is an
unbiased estimate of ``P(T > n)`` (importance weights of the conditioned draws), smooth
in the gains except where a failure other than stubbing occurs (those count in full, a
step in the objective, as in Monte Carlo). Stubbing is how these runners fail on
stochastic ground: of 256 runs x 500 strides at the paper's robot on sigma 30-50 mm,
and at mu 0-0.2 s, k 5600-12000 N/m on sigma 20-40 mm, every failure but one was a stub
(measured); soft legs (k 3000 N/m) that fail within two strides fail otherwise.

Over a batch, with ``A = sum_{n=1..N} S_{n-1}`` (expected strides attempted) and
``B = sum_n S_{n-1} (1 - F(c_n) ok_n)`` (the probability of failing within ``N``; written
as a sum so that it keeps its relative precision when it is small), the escape rate
per stride is ``rate = sum B / sum A`` and the mean first-passage time ``1 / rate``:
the censored exponential estimate of :func:`slipjax.analyses.mfpt.monte_carlo` (failures over
strides taken), in expectation, without its noise. The objective
(:class:`Objective`) is ``log10 rate``, i.e. ``-log10 MFPT``: minimising it maximises
the mean first-passage time, and its scale does not depend on how long the runner
survives.

Runs start from the parameters' apex ``(y0, vx0)`` and first run ``warmup`` strides on
flat ground (they count only through a failure), so that the stochastic strides start
near the flat-ground gait, as :func:`slipjax.analyses.mfpt.monte_carlo` starts at its fixed
point. Float64 is needed where the rate is small (``B ~ 1e-8``).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np
from jax import lax

from ..model import control
from ..model.ground import Ground
from ..model.integrate import checkpointed, depends_on_params, initial_apex, stride
from ..model.params import Params, SimConfig, validate
from ..model.records import OK
from ..model.stance import batched_like
from ..model.terrain import check_ground, level

DEFAULT_WARMUP = 20
"""Flat-ground strides before the stochastic ones (the gait settles within them)."""
WARMUP_MAX = 10_000
"""The most flat-ground strides :class:`Objective` accepts."""
U_CLIP = 1e-9
"""Uniform draws are kept inside ``[U_CLIP, 1 - U_CLIP]`` (``dh`` within about 6 sigma)."""
_TINY = 1e-300


class Objective(NamedTuple):
    """The survival objective on stochastic ground (static; hashable): ``dist`` 'gauss'
    (``scale`` = sigma [m]) or 'uniform' (``scale`` = a [m]), ``warmup`` flat strides.
    The problem's "terrain" is the batch of uniform draws ``u`` (runs, strides)."""

    dist: str = "gauss"
    scale: float = 0.02
    warmup: int = DEFAULT_WARMUP

    def check(self) -> "Objective":
        """Itself, checked: the ground (:func:`slipjax.model.terrain.check_ground`) and
        ``0 <= warmup <= WARMUP_MAX`` (``ValueError`` naming the setting otherwise)."""
        check_ground(self.dist, self.scale)
        if not (isinstance(self.warmup, (int, np.integer)) and 0 <= self.warmup <= WARMUP_MAX):
            raise ValueError(f"warmup={self.warmup!r} is out of range: need an integer "
                             f"0 <= warmup <= {WARMUP_MAX}")
        return self

    def sample(self, p: Params, u, cfg: SimConfig, weights, h):
        """One run: ``(parts = [A, B], status, parts)`` (see the module docstring)."""
        del weights
        parts, status = sample(p, u, cfg, self, h)
        return parts, status, parts

    @staticmethod
    def finish(mean_parts):
        """``log10(rate)`` from the batch means of ``[A, B]`` (``-log10`` of the MFPT)."""
        return jnp.log10((mean_parts[1] + _TINY) / (mean_parts[0] + _TINY))


def stub_cdf(obj: Objective, c):
    """``F(c)``, the probability that the ground rises by less than ``c`` [m]
    (:meth:`slipjax.model.ground.Ground.cdf`)."""
    return Ground(obj.dist, obj.scale).cdf(c)


def stub_hazard(obj: Objective, c):
    """``1 - F(c)``, the probability that the stride stubs when its foot is ``c`` [m] above
    the ground it leaves (:meth:`slipjax.model.ground.Ground.sf`: computed directly, so that it
    keeps its precision when small)."""
    return Ground(obj.dist, obj.scale).sf(c)


def conditioned_step(obj: Objective, u, c):
    """``dh = F^-1(u F(c))`` [m]: the ground change given that it stays below ``c``."""
    q = u * stub_cdf(obj, c)
    if obj.dist == "gauss":
        q = jnp.clip(q, 1e-300, 1.0 - 1e-16)
    return Ground(obj.dist, obj.scale).ppf(q)


def foot_clearance(p: Params, a):
    """``c`` [m]: the foot's height at apex ``a``, at the touchdown angle the controller
    chooses there (Eqs. 5-8), above the ground the runner leaves (``a.href``)."""
    theta, _ = control.touchdown_angle(p, a.vx, a.xbar, a.ts_prev)
    return a.y - p.r0 * jnp.cos(theta) - a.href


def sample(p: Params, u, cfg: SimConfig, obj: Objective, h):
    """``([A, B], status)`` of one run on conditioned ground ``u`` (``(N,)`` draws).

    ``p``: one robot; ``h``: its stance step [s]; traceable and differentiable (forward
    and reverse mode, through :func:`slipjax.model.integrate.stride`)."""
    ground0 = level(jnp.zeros_like(p.m))  # the flat ground of the warm-up, at 0
    # every carry leaf of the two scans batched (and, differentiated, carrying a tangent)
    # from the start, as the stride scan's of simulate: otherwise JAX batches and
    # linearizes their bodies again once a pass has made them so (docs/performance.md,
    # "Scan bodies batched once")
    a = depends_on_params(initial_apex(p, ground0), p)

    def flat(a, n):
        nxt, _ = stride(p, ground0, a, n, cfg, h)
        return nxt, None

    if obj.warmup:
        a, _ = lax.scan(checkpointed(flat, cfg), a, jnp.arange(1, obj.warmup + 1, dtype=jnp.int32))
    s0 = (a.status == OK).astype(a.y.dtype)

    def step(carry, x):
        a, s, big_a, big_b = carry
        n, un = x
        c = foot_clearance(p, a)
        f, hz = stub_cdf(obj, c), stub_hazard(obj, c)
        dh = conditioned_step(obj, un, c)
        nxt, _ = stride(p, level(a.href + dh), a, n, cfg, h)
        ok = (nxt.status == OK).astype(s.dtype)
        big_a = big_a + s
        big_b = big_b + s * (hz + f * (1.0 - ok))
        return (nxt, s * f * ok, big_a, big_b), None

    n = jnp.arange(obj.warmup + 1, obj.warmup + 1 + u.shape[0], dtype=jnp.int32)
    z = jnp.zeros_like(s0)
    c0 = batched_like((s0, z, z + (1.0 - s0)), a.y)
    (last, _, big_a, big_b), _ = lax.scan(checkpointed(step, cfg), (a,) + c0, (n, u))
    return jnp.stack([big_a, big_b]), last.status


def draws(seeds: Sequence[int], n_strides: int) -> np.ndarray:
    """Uniform draws ``u`` (one row of ``n_strides`` per seed, in ``[U_CLIP, 1 - U_CLIP]``):
    run ``i`` of a batch is reproducible from its seed alone."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("give at least one seed")
    if any(s < 0 for s in seeds):
        raise ValueError("seeds must be >= 0")
    rows = [np.random.default_rng([s, 0x5EED]).random(int(n_strides)) for s in seeds]
    return np.clip(np.stack(rows), U_CLIP, 1.0 - U_CLIP)


def problem(names: Sequence[str], params: Params, obj: Objective, seeds: Sequence[int],
            n_strides: int, cfg: SimConfig | None = None):
    """The survival objective over one run per seed (``n_strides`` stochastic strides after
    ``obj.warmup`` flat ones), as a :class:`slipjax.analyses.gradients.Problem` for
    :func:`slipjax.analyses.tune.tune`, :func:`slipjax.analyses.gradients.value_and_grad` and
    :func:`slipjax.analyses.gradients.finite_difference`."""
    from . import gradients as G

    obj = obj.check()
    if not (isinstance(n_strides, (int, np.integer)) and 1 <= n_strides <= 100_000):
        raise ValueError(f"n_strides={n_strides!r} is out of range: need 1 <= n_strides <= 100000")
    cfg = SimConfig(n_strides=int(n_strides)) if cfg is None else cfg._replace(n_strides=int(n_strides))
    u = draws(seeds, n_strides)
    return G.problem(names, params, u, cfg, objective=obj)


class Estimate(NamedTuple):
    """:func:`estimate`'s result for one robot."""

    mfpt: float  # strides: 1 / rate
    rate: float  # escape rate per stride
    strides: float  # mean expected strides attempted per run, A (at most n_strides)
    failed: float  # mean probability of failing within the strides, B
    hard_failures: int  # runs that failed other than by stubbing (or in the warm-up)


def estimate(params: Params, obj: Objective, seeds: Sequence[int] = range(64),
             n_strides: int = 300, cfg: SimConfig = SimConfig()) -> Estimate:
    """The smooth MFPT estimate of one robot (no derivatives): compare
    :func:`slipjax.analyses.mfpt.monte_carlo` and :func:`slipjax.analyses.mfpt.mfpt`."""
    from . import gradients as G

    params = validate(params)
    prob = problem(("mu",), params, obj, seeds, n_strides, cfg)
    _, (status, per) = G.value(prob)
    parts = np.asarray(per, float).mean(axis=0)
    rate = float(parts[1] / parts[0]) if parts[0] > 0 else float("inf")
    return Estimate(1.0 / rate if rate > 0 else float("inf"), rate, float(parts[0]),
                    float(parts[1]), int(np.sum(np.asarray(status) != OK)))
