"""The MFPT chain on a mesh grown by reachability (Saglam & Byl, RSS 2014).

The state is the Markov state of stochastic ground (:mod:`slipjax.analyses.stability`:
``z = (h, vx, xbar, dE_plus[, ts_prev])``, the apex height above the foothold, the speed
and the controller's memory); one stride onto ground ``dh`` higher is
:func:`slipjax.analyses.stability.return_map` with ``dh``.

**Growth** (:func:`grow`). The mesh starts as the flat-ground fixed point ``z*``. From
every new node, one stride per node of the quadrature of ``dh`` (below); all new nodes of
a round, of every configuration of a batch, times all their quadrature nodes run as one
batched one-stride map (:func:`slipjax.engine.edge.spread` + :func:`slipjax.engine.edge.map_chunks`).
A landing state farther than ``threshold`` from every node (Euclidean distance in the
scaled coordinates ``(z - z*) / s``) becomes a node (greedily, the heaviest landing first,
so that two landings closer than the threshold make one node); the others are
represented by their nearest node. Rounds repeat until no node is added (or
``max_nodes`` is reached: the mesh is then not closed, its unexpanded nodes absorb, and
the result is flagged unresolved). The chain is closed by construction: every landing is
within ``threshold`` of a node.

**Scaled coordinates.** ``s_k = sqrt(Sigma_kk)``, the stationary standard deviation of
the linearised chain ``dz' = J dz + b dh`` about ``z*`` (``J`` the Floquet Jacobian,
``b`` the least-squares slope of the first round's landings in ``dh``), from the discrete
Lyapunov equation ``Sigma = J Sigma J^T + Var(dh) b b^T``: a threshold of 0.25 is then a
quarter of the spread the runner's states have, whatever the ground's scale and the
gains. Where ``J`` has a multiplier of modulus 0.995 or more (or the equation fails),
the first round's spread stands in.

**Quadrature of dh, per node.** The stride stubs exactly when the ground rises by more
than the foot's clearance ``c`` at the apex (:func:`slipjax.analyses.survival.foot_clearance`),
so the stub probability is the ground's tail ``1 - F(c)``, computed in log space
(:meth:`slipjax.model.ground.Ground.log_sf`; exact, however small). The rest, ``dh`` in
``[lo, min(c, hi)]`` with ``lo, hi = -+11.5 sigma`` (the 1e-30 quantiles; ``-+a`` on
uniform ground), is integrated by the ``order``-point Gauss rule of the ground restricted
to that interval (:meth:`~slipjax.model.ground.Ground.rule`: exact for polynomials of degree
``2 order - 1``); a quadrature stride that fails sends its weight to failure. One more
stride per node, at ``lo``, checks the deep step down: where it fails, the lower failure
threshold is bisected in ``log F`` and the rule is taken on the interval above it (its
mass below is failure, in log space). On uniform ground a stride at ``+a`` (where
``c > a``) and the one at ``-a`` also seed the mesh (weight 0), so that the mesh holds the
ends of the reachable set. The mass beyond the quadrature's range (below ``lo`` where the
stride at ``lo`` survived, between ``hi`` and ``c``: about 1e-30 per stride on Gaussian
ground, none on uniform) is not simulated: it goes to an absorbing state of its own;
``tail_mass`` is the probability that a run from ``z*`` ends there rather than failing.

**The stub at the landing** (``stub='landing'``, the default). Each landing's clearance
comes back from the same stride, so the next stride's stub probability is taken at the
exact landing state, before the landing goes onto its node: a chain state is "at this
node, about to take a stride that does not stub", whose transitions are the node's rule
given ``dh < c``. Taking it at the node instead (``'node'``) smears the clearance over the
threshold, and the stub probability, convex in the state near the edge of the reachable
set, grows (Jensen): on uniform ground at a = 77 mm the chain gave 1.8e4 at the node
against 4.3e4 at the landing and 4.0e4 (3.5e4-4.6e4) by Monte Carlo.

**Bounded ground** (:func:`cell_stubs`). On uniform ground each node's probability that
the stride after its next one stubs is the average, over the landings the node stands
for and weighted by how often the runner lands there, of each landing's own
(:func:`next_stubs`): near the noise below which the runner never fails it is nonzero
only on a sliver of states at the edge of the reachable set, whose outer side the edge
nodes lie on.

**Solution** (:func:`solve`). Over the nodes the chain reaches from ``z*``: the MFPT by
sparse LU of ``I - Q`` with its diagonal from the outflows (exit plus the other nodes, so
a small exit probability is not lost to ``1 - Q_ii``), checked by one step of iterative
refinement; the escape rate ``pi . exit`` from the quasi-stationary distribution ``pi``
(never ``1 - lambda``). ``resolved`` is False where the MFPT is a lower bound: the mesh
hit ``max_nodes``, ``tail_mass`` exceeds 1 %, the refinement moves it by more than 1e-6
(beyond float64: ``1 / rate`` or :data:`RESOLVABLE`, the smaller), or it exceeds
:data:`RESOLVABLE` (reported as that).
``never_fails``: bounded ground on which no node of the closed mesh has any failing or
tail mass: the MFPT is ``inf``.

The MFPT counts strides up to and including the failing one (``m = 1 + Q m``).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from ..engine import edge
from . import stability
from ..model.ground import Ground
from ..model.params import FLOAT_FIELDS, Params, SimConfig, impulse_for
from ..engine.runner import as_host

DEFAULT_THRESHOLDS = {"gauss": 0.5, "uniform": 0.25}
"""Distance in scaled coordinates below which a landing state is represented by a node,
by ground (``MeshSettings(threshold=None)``; the refinement table of
``benchmarks/mfpt.py --refine``: halving them changed the MFPT by less than 10 % where
the chain agrees with Monte Carlo). Uniform ground fails only at the edge of the
reachable set, which takes a finer mesh; its meshes are some 5 times smaller at one
threshold."""
DEFAULT_THRESHOLD = DEFAULT_THRESHOLDS["gauss"]
DEFAULT_ORDERS = {"gauss": 8, "uniform": 32}
"""Gauss nodes of ``dh`` per mesh node, by ground (``MeshSettings(order=None)``). Converged
on Gaussian ground (twice as many moved the MFPT by 1-7.5 %). On uniform ground near the
noise below which the runner never fails (a = 75 mm, 1.9e6 strides by Monte Carlo), 16
nodes gave 0.88 of Monte Carlo and moved by +10.5 % when the threshold was halved; 32
give 0.99 of it and move by +0.4 % (docs/mfpt.md#refinement). They take about twice the
strides a node."""
DEFAULT_ORDER = DEFAULT_ORDERS["gauss"]
DEFAULT_MAX_NODES = 20000
"""The most nodes one configuration's mesh may have (beyond: not closed, unresolved)."""
DEFAULT_BISECT = 8
"""Bisections of a lower failure threshold of ``dh`` (in ``log F``)."""
TAIL = 1e-30
"""Gaussian ground's mass below ``lo`` (and above ``hi``): ``lo = F^-1(TAIL)``, -11.5 sigma."""
DEFAULT_GRADE = 2.0
"""Scaled distance from the fixed point beyond which the threshold grows in proportion to
it. Ungraded, the Gaussian quadrature's outer nodes (4 sigma) carried the mesh far from
the runner's mass: 20000 nodes at threshold 0.5 without closing, against 689 graded
(paper's point, sigma 50 mm; the same MFPT within 0.3 %)."""
MAX_ROUNDS = 400
RESOLVE = 0.01
"""The most probability that a run from ``z*`` may have of ending through the tail (rather
than failing) in a resolved result."""
RESOLVABLE = 1e12
"""The largest MFPT reported as a value; beyond it, or beyond float64's resolution of the
solve (its iterative refinement moves it by more than 1e-6), it is reported as this bound
with ``resolved`` False: "at least this long"."""


KEEP_MOVING = 0.5
"""``grow_nodes(moving=True)``: a landing farther than the (ungraded) threshold from every
node, and farther than this fraction of its stride's own displacement, becomes a node. At
the paper's point, Gaussian ground 50 mm, the MFPT-optimal ``mu`` among 0:0.3:7 (without
it: only a landing held on its own node became one) claimed 246 strides against Monte
Carlo's 126 of the same policy; with it 229 against 198 (1575 nodes; both measured with
``policy.NEIGHBOURS`` 5, since raised to 9: the policy table of docs/mfpt.md gives chain against Monte Carlo at 9)."""
CHAIN_FIELDS = tuple(f for f in FLOAT_FIELDS if f != "x0")
"""The float parameters that an MFPT map's axes (``slipjax mfpt --grid``) and a policy's
actions (:class:`slipjax.analyses.policy.Actions`) may set: all but ``x0``, the start's
horizontal position, which the chain's state (the apex above its foothold) does not hold."""


def check_chain_field(name: str, label: str) -> str:
    """``name`` if it is one of :data:`CHAIN_FIELDS`, else ``ValueError`` starting with
    ``label`` (what names it: an axis, a policy parameter, a command-line flag): the one
    check of an MFPT map's axes and a policy's parameter."""
    if name not in CHAIN_FIELDS:
        raise ValueError(f"{label}: need a float parameter of the runner, one of {', '.join(CHAIN_FIELDS)}")
    return name


SPREADS = ("nearest", "simplex")
"""How a landing state goes onto the mesh: all to its nearest node, or by barycentric
weights on the Delaunay simplex of nodes that holds it (nearest outside their hull)."""
STUBS = ("landing", "node")
"""Where a stride's stub probability is taken: at the exact landing state before it goes
onto the mesh (the node's transitions then given that it does not stub), or at the node
that represents it."""


class MeshSettings(NamedTuple):
    """How the mesh is grown (see the module docstring)."""

    threshold: float | None = None  # None: DEFAULT_THRESHOLDS of the ground
    order: int | None = None  # None: DEFAULT_ORDERS of the ground
    max_nodes: int = DEFAULT_MAX_NODES
    bisect: int = DEFAULT_BISECT
    spread: str = "nearest"
    stub: str = "landing"
    grade: float = DEFAULT_GRADE

    def check(self, ground: Ground | None = None) -> "MeshSettings":
        """Itself, checked (``ValueError`` naming the setting and its range), with the
        ground's default threshold and order filled in where they are None."""
        t = self.threshold
        if t is None:
            t = DEFAULT_THRESHOLDS[ground.dist] if ground is not None else DEFAULT_THRESHOLD
        if self.order is None:
            self = self._replace(order=DEFAULT_ORDERS[ground.dist] if ground is not None else DEFAULT_ORDER)
        if not (isinstance(t, (int, float, np.floating)) and np.isfinite(t) and 0.01 <= t <= 10.0):
            raise ValueError(f"threshold={t!r} is out of range: need 0.01 <= threshold <= 10")
        for name, lo, hi in (("order", 1, 64), ("max_nodes", 1, 10_000_000), ("bisect", 0, 60)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and lo <= v <= hi):
                raise ValueError(f"{name}={v!r} is out of range: need an integer {lo} <= {name} <= {hi}")
        grade = self.grade
        if not (isinstance(grade, (int, float, np.floating)) and grade > 0):
            raise ValueError(f"grade={grade!r} is out of range: need grade > 0 (inf: no grading)")
        if self.stub not in STUBS:
            raise ValueError(f"stub={self.stub!r}: need one of {', '.join(STUBS)}")
        if self.spread not in SPREADS:
            raise ValueError(f"spread={self.spread!r}: need one of {', '.join(SPREADS)}")
        return self._replace(threshold=float(t), grade=float(grade), order=int(self.order), max_nodes=int(self.max_nodes),
                             bisect=int(self.bisect))


# ----------------------------------------------------------------- batched one-stride maps


def take(params: Params, index, n_robots: int) -> Params:
    """``params`` of one robot (scalar leaves) or one per robot (leaves of ``n_robots``)
    taken at ``index``."""
    def pick(v):
        v = np.asarray(v)
        return v if v.ndim == 0 else v[index] if len(v) == n_robots else v
    return Params(*(pick(v) for v in params))


def _stride_one(p: Params, z, dh, cfg: SimConfig, measured: bool):
    """One stride: the landing apex state, whether the stride survived, and the foot's
    clearance at the landing apex (where the next stride's stub threshold lies)."""
    from .survival import foot_clearance

    z1, ok = stability.return_map(p, z, cfg, measured=measured, with_status=True, dh=dh)
    return z1, ok, foot_clearance(p, stability.apex_of(p, z1, measured))


def _clearance_one(p: Params, z, measured: bool):
    from .survival import foot_clearance

    return foot_clearance(p, stability.apex_of(p, z, measured))


def _devices() -> int:
    import jax
    return len(jax.local_devices())


def strides(params: Params, z: np.ndarray, dh: np.ndarray, cfg: SimConfig = SimConfig(),
            measured: bool = False, progress=None):
    """One stride from each state ``z[i]`` onto ground ``dh[i]`` higher (``params``: one
    robot or one per row). ``(z', ok)`` as NumPy arrays; calls of
    :data:`slipjax.engine.edge.MAP_LANES` lanes, on the local devices in turn."""
    return landings(params, z, dh, cfg, measured, progress)[:2]


def landings(params: Params, z: np.ndarray, dh: np.ndarray, cfg: SimConfig = SimConfig(),
             measured: bool = False, progress=None):
    """:func:`strides` with the foot's clearance [m] at each landing apex: ``(z', ok, c')``."""
    n = len(z)
    fn = edge.spread(_stride_one, (impulse_for(params, cfg), bool(measured)), _devices(), values=True)
    return edge.map_chunks(fn, (as_host(params, n), np.asarray(z, float), np.asarray(dh, float)), n,
                           edge.MAP_LANES, progress=progress)


def clearances(params: Params, z: np.ndarray, measured: bool = False) -> np.ndarray:
    """The foot's clearance ``c`` [m] at each apex state ``z[i]``: the stride from it stubs
    when the ground rises by more than ``c``."""
    n = len(z)
    fn = edge.spread(_clearance_one, (bool(measured),), _devices())
    return np.asarray(edge.map_chunks(fn, (as_host(params, n), np.asarray(z, float)), n, edge.MAP_LANES),
                      float)


# ----------------------------------------------------------------- the quadrature of one node


def _range(ground: Ground):
    """``(lo, hi)`` [m]: the quadrature's range of ``dh``."""
    if ground.dist == "gauss":
        x = float(ground.ppf(np.asarray(TAIL)))
        return x, -x
    return -float(ground.scale), float(ground.scale)


def _intervals(ground: Ground, c: np.ndarray, lo: np.ndarray):
    """Per node, from its clearance and the lower end of its surviving ``dh``: the
    interval of the rule ``(lo, hi)``, the stub probability and the upper tail mass."""
    _, top = _range(ground)
    hi = np.minimum(c, top)
    stub = np.exp(ground.log_sf(c))
    upper_tail = np.where(c > top, np.maximum(ground.sf(np.asarray(top)) - stub, 0.0), 0.0)
    return lo, np.maximum(hi, lo), stub, upper_tail


class Rows(NamedTuple):
    """The one-stride maps of a set of nodes (rows)."""

    land: np.ndarray  # (n, order, d) landing states
    ok: np.ndarray  # (n, order) the stride survived
    w: np.ndarray  # (n, order) the quadrature weights
    stub: np.ndarray  # (n,) the node's own stub probability, 1 - F(c)
    p_low: np.ndarray  # (n,) the mass below a failing deep step down
    tail: np.ndarray  # (n,) mass beyond the quadrature's range (not simulated)
    seeds: np.ndarray  # (n, e, d) landings of the check strides (weight 0; NaN where failed)
    dh: np.ndarray  # (n, order) the quadrature's ground changes [m]
    log_f: np.ndarray  # (n,) log F(c): the log of the node's probability of not stubbing
    s_land: np.ndarray  # (n, order) the stub probability of the stride after each landing
    c_land: np.ndarray  # (n, order) the foot's clearance [m] at each landing apex

    @property
    def p_fail(self):
        """(n,) the probability that the stride from the node fails."""
        return np.minimum(self.stub + self.p_low + (self.w * ~self.ok).sum(axis=1), 1.0)

    @property
    def cond(self):
        """(n,) ``1 / F(c)``: the node's weights given that its stride does not stub (0
        where it always stubs)."""
        live = np.isfinite(self.log_f)
        return np.where(live, np.exp(-np.where(live, self.log_f, 0.0)), 0.0)

    @property
    def keep(self):
        """(n, order) each landing's weight given that the node's stride does not stub,
        times the probability that the landing's own next stride does not stub
        (``stub='landing'``)."""
        return self.w * self.cond[:, None] * (1.0 - self.s_land)


def node_rows(params: Params, z: np.ndarray, ground: Ground, order: int = DEFAULT_ORDER,
              bisect: int = DEFAULT_BISECT, cfg: SimConfig = SimConfig(), measured: bool = False) -> Rows:
    """The quadrature strides of nodes ``z`` (rows; ``params``: one robot or one per row):
    see the module docstring. One batched call for all nodes x (quadrature + check)
    strides; nodes whose deep step down fails take ``bisect`` more (small) calls and one
    to redo their quadrature."""
    n, d = z.shape
    lo0, _ = _range(ground)
    c = clearances(params, z, measured)
    uniform = ground.dist == "uniform"
    lo = np.full(n, lo0)
    lo, hi, stub, up_tail = _intervals(ground, c, lo)
    dh, w = ground.rule(lo, hi, order)
    checks = [np.full(n, lo0)] + ([np.full(n, float(ground.scale))] if uniform else [])
    e = len(checks)
    allh = np.concatenate([dh, np.stack(checks, 1)], 1)
    idx = np.repeat(np.arange(n), order + e)
    z1, ok, c1 = landings(take(params, idx, n), z[idx], allh.ravel(), cfg, measured)
    z1, ok, c1 = z1.reshape(n, order + e, d), ok.reshape(n, order + e), c1.reshape(n, order + e)
    land, okq, c_land = z1[:, :order], ok[:, :order].copy(), c1[:, :order].copy()
    seeds = np.where(ok[:, order:, None], z1[:, order:], np.nan)
    if uniform:  # the stride at +a is only a seed where the foot clears +a (c > a)
        seeds[:, 1] = np.where((c > ground.scale)[:, None], seeds[:, 1], np.nan)
    low_ok = ok[:, order]
    p_low = np.zeros(n)
    tail = up_tail + np.where(low_ok & ~uniform, ground.cdf(np.asarray(lo0)), 0.0)
    bad = np.flatnonzero(~low_ok & (hi > lo))
    if bad.size:
        # the deep step down fails: bisect its threshold between lo0 and the lowest surviving node
        good = np.where(okq[bad], dh[bad], np.inf).min(axis=1)
        has = np.isfinite(good)
        good = np.where(has, good, hi[bad])
        t_bad, t_good = ground.log_cdf(np.full(bad.size, lo0)), ground.log_cdf(good)
        t_bad = np.maximum(t_bad, t_good - 745.0)  # F below exp(-745) is 0 in float64
        pb = take(params, bad, n)
        for _ in range(int(bisect)):
            t_mid = 0.5 * (t_bad + t_good)
            _, ok_mid = strides(pb, z[bad], ground.log_cdf_inv(t_mid), cfg, measured)
            t_good, t_bad = np.where(ok_mid, t_mid, t_good), np.where(ok_mid, t_bad, t_mid)
        t_f = 0.5 * (t_bad + t_good)
        lo_b = ground.log_cdf_inv(t_f)
        p_low[bad] = np.exp(t_f)
        lo[bad] = np.minimum(lo_b, hi[bad])
        dh_b, w_b = ground.rule(lo[bad], hi[bad], order)
        ib = np.repeat(bad, order)
        zb, okb, cb = landings(take(params, ib, n), z[ib], dh_b.ravel(), cfg, measured)
        land[bad] = zb.reshape(bad.size, order, d)
        okq[bad] = okb.reshape(bad.size, order)
        c_land[bad] = cb.reshape(bad.size, order)
        w[bad] = w_b
        dh[bad] = dh_b
    w = np.where(hi[:, None] > lo[:, None], w, 0.0)
    s_land = np.where(okq, np.exp(ground.log_sf(c_land)), 0.0)
    return Rows(land, okq, w, stub, p_low, tail, seeds, dh, ground.log_cdf(c), s_land, c_land)


# ----------------------------------------------------------------- growing the mesh


class Mesh(NamedTuple):
    """One configuration's mesh and its chain."""

    nodes: np.ndarray  # (N, d) apex states; node 0 is the fixed point z*
    scale: np.ndarray  # (d,) the scaled coordinates' units
    Q: object  # scipy.sparse CSR (N, N) node-to-node transitions
    p_fail: np.ndarray  # (N,) probability that a transition from the node ends in failure
    tail: np.ndarray  # (N,) mass beyond the quadrature's range (and of unexpanded nodes)
    closed: bool  # growth stopped because no node was added (not at max_nodes)
    rounds: int
    maps: int  # one-stride maps taken (quadrature, check and cell_stubs strides; bisections excluded)
    extra: np.ndarray  # (N,) strides a failure adds beyond the transition ("landing" stubs: 1 each)
    stub0: float  # the probability that the very first stride from z* stubs (0 if "node")
    p_first: float  # the probability that the first stride from z* fails


def grow(params: Params, z_star: np.ndarray, jac: np.ndarray, rho: np.ndarray, ground: Ground,
         settings: MeshSettings = MeshSettings(), cfg: SimConfig = SimConfig(),
         measured: bool = False, progress=None) -> list:
    """The meshes of a batch of configurations (``params`` with leaves of ``len(z_star)``;
    ``z_star``, ``jac``, ``rho``: their fixed points, Floquet Jacobians and spectral
    radii), grown together: each round's new nodes of every configuration run as one
    batch. Returns a list of :class:`Mesh`."""
    st = settings.check(ground)
    grown = grow_nodes(params, z_star, jac, rho, ground, st, cfg, measured, progress)
    meshes = [assemble(g.nodes, g.scale, g.store[0], g.closed, g.rounds, g.maps, z_star[i], st.spread, st.stub)
              for i, g in enumerate(grown)]
    if ground.dist in BOUNDED and st.stub == "landing":
        meshes = cell_stubs(params, meshes, grown, ground, cfg, measured, st.spread)
    return meshes


class Grown(NamedTuple):
    """One configuration's grown nodes and the one-stride maps of each (:func:`grow_nodes`)."""

    nodes: np.ndarray  # (N, d) apex states; node 0 is the fixed point z*
    scale: np.ndarray  # (d,) the scaled coordinates' units
    store: list  # per action: a list of (node indices, Rows) of each round
    closed: bool
    rounds: int
    maps: int


def grow_nodes(params: Params, z_star: np.ndarray, jac: np.ndarray, rho: np.ndarray, ground: Ground,
               settings: MeshSettings = MeshSettings(), cfg: SimConfig = SimConfig(),
               measured: bool = False, progress=None, *, actions: tuple | None = None,
               scale: np.ndarray | None = None, moving: bool = False) -> list:
    """The growth of :func:`grow`, one :class:`Grown` per configuration. ``actions``: the
    parameters of each action a stride may take (a tuple of ``Params`` like ``params``;
    default ``(params,)``): every new node takes the quadrature's strides under every
    action, and the mesh is what any sequence of actions reaches
    (:mod:`slipjax.analyses.policy`). ``scale``: the scaled coordinates' units ``(c, d)``
    (default: from the first round of action 0, :func:`scale_of`). ``moving``: no cell is
    wider than :data:`KEEP_MOVING` times the stride that lands in it: a landing farther
    than the (ungraded) threshold from every node and farther than that fraction of its
    own displacement also becomes a node. Where an action does not regulate a direction
    (``mu`` 0: the speed drifts), the graded cells far from ``z*`` would otherwise hold the
    runner still, and a policy would park it there (the policy's mesh,
    :mod:`slipjax.analyses.policy`)."""
    from scipy.spatial import cKDTree

    st = settings.check(ground)
    acts = (params,) if actions is None else tuple(actions)
    n_act = len(acts)
    c, d = z_star.shape
    phys = np.asarray(stability.scales(as_host(params, c), measured), float).T.reshape(c, d)
    nodes = [z_star[i][None, :].copy() for i in range(c)]
    store: list = [[[] for _ in range(n_act)] for _ in range(c)]  # per config, per action
    new = [np.array([0]) for _ in range(c)]
    scales = [None] * c if scale is None else [np.asarray(s, float) for s in scale]
    closed = np.zeros(c, bool)
    rounds = np.zeros(c, int)
    maps = np.zeros(c, int)
    e = 2 if ground.dist == "uniform" else 1
    for _ in range(MAX_ROUNDS):
        live = [i for i in range(c) if len(new[i])]
        if not live:
            break
        owner = np.concatenate([np.full(len(new[i]), i) for i in live])
        zz = np.concatenate([nodes[i][new[i]] for i in live])
        k_all = len(owner)
        pa = [as_host(take(a, owner, c), k_all) for a in acts]
        p_rows = Params(*(np.concatenate(v) for v in zip(*pa))) if n_act > 1 else pa[0]
        rows = node_rows(p_rows, np.tile(zz, (n_act, 1)), ground, st.order, st.bisect, cfg, measured)
        at = 0
        for i in live:
            k = len(new[i])
            rs = [Rows(*(v[a * k_all + at:a * k_all + at + k] for v in rows)) for a in range(n_act)]
            at += k
            for a, r in enumerate(rs):
                store[i][a].append((new[i], r))
            rounds[i] += 1
            maps[i] += k * (st.order + e) * n_act
            if scales[i] is None:
                scales[i] = scale_of(z_star[i], jac[i], float(rho[i]), rs[0], ground, phys[i])
            s = scales[i]
            cand = np.concatenate([x for r in rs for x in (r.land[r.ok], r.seeds.reshape(-1, d))])
            wc = np.concatenate([x for r in rs for x in
                                 (r.w[r.ok], np.full(r.seeds.shape[0] * r.seeds.shape[1], -1.0))])
            src = np.concatenate([x for r in rs for x in
                                  (np.broadcast_to(new[i][:, None], r.ok.shape)[r.ok],
                                   np.repeat(new[i], r.seeds.shape[1]))])
            keep = np.all(np.isfinite(cand), axis=1)
            cand, wc, src = cand[keep], wc[keep], src[keep]
            if len(nodes[i]) >= st.max_nodes or cand.size == 0:
                new[i] = np.array([], int)
                continue
            u = (cand - z_star[i]) / s
            radius = radius_at(u, st.threshold, st.grade)
            dist, nn = cKDTree((nodes[i] - z_star[i]) / s).query(u, k=1)
            if moving:  # no cell wider than KEEP_MOVING x the stride that lands in it
                src_u = (nodes[i][src] - z_star[i]) / s
                moved = np.linalg.norm(u - src_u, axis=1)
                radius = np.maximum(st.threshold, np.minimum(radius, KEEP_MOVING * moved))
            far = dist > radius
            u, wc, radius = u[far], wc[far], radius[far]
            order = np.argsort(-wc, kind="stable")
            u, radius = u[order], radius[order]
            accepted = thin(u, radius)
            room = st.max_nodes - len(nodes[i])
            accepted = accepted[:room]
            first = len(nodes[i])
            nodes[i] = np.concatenate([nodes[i], z_star[i] + u[accepted] * s])
            new[i] = np.arange(first, len(nodes[i]))
        for i in range(c):
            if not len(new[i]) and len(nodes[i]) < st.max_nodes:
                closed[i] = True
        if progress is not None:
            progress(sum(len(new[i]) for i in range(c)))
    return [Grown(nodes[i], scales[i], store[i], bool(closed[i]), int(rounds[i]), int(maps[i])) for i in range(c)]


def scale_of(z_star, jac, rho, r: Rows, ground: Ground, phys):
    """The scaled coordinates' units of one configuration (module docstring), from its
    first round (node 0, the fixed point)."""
    x = r.dh[0]
    dz = r.land[0] - z_star
    wx = r.w[0] * r.ok[0]
    b = (wx[:, None] * dz * x[:, None]).sum(0) / max(float((wx * x * x).sum()), 1e-300)
    spread = np.sqrt((wx[:, None] * dz ** 2).sum(0) / max(float(wx.sum()), 1e-300))
    s = None
    if np.isfinite(rho) and rho < 0.995 and np.all(np.isfinite(jac)):
        from scipy.linalg import solve_discrete_lyapunov

        try:
            sig = solve_discrete_lyapunov(jac, ground.variance * np.outer(b, b))
            s = np.sqrt(np.maximum(np.diag(sig), 0.0))
        except Exception:  # noqa: BLE001 - no stationary covariance: the fallback below
            s = None
    if s is None or not np.all(np.isfinite(s)) or not np.any(s > 0):
        s = spread
    return np.maximum(s, 1e-6 * phys)


def radius_at(u: np.ndarray, threshold: float, grade: float) -> np.ndarray:
    """The threshold at scaled points ``u`` (rows): ``threshold`` within ``grade`` of the
    fixed point, growing in proportion to the distance beyond it (:data:`DEFAULT_GRADE`)."""
    return threshold * np.maximum(1.0, np.linalg.norm(u, axis=1) / grade)


def thin(u: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Indices of a greedy subset of the points ``u`` (rows, in order of preference): each
    is kept unless a kept one lies within its radius ``r``."""
    from scipy.spatial import cKDTree

    if len(u) == 0:
        return np.array([], int)
    near = cKDTree(u).query_ball_point(u, r)
    taken = np.zeros(len(u), bool)
    out = []
    for j in range(len(u)):
        if taken[j]:
            continue
        out.append(j)
        taken[near[j]] = True
    return np.asarray(out, int)


def assemble(nodes, scale, store, closed, rounds, maps, z_star, spread="nearest",
             stub="landing") -> Mesh:
    """The chain of one grown mesh: each surviving landing goes onto the nodes by
    ``spread`` (:data:`SPREADS`); the stub probability taken at the node or at the
    landing (``stub``, :data:`STUBS`)."""
    from scipy import sparse

    n, d = nodes.shape
    p_fail, extra = np.zeros(n), np.zeros(n)
    tail = np.ones(n)  # unexpanded nodes (max_nodes) absorb here
    rows, lands, ws = [], [], []
    stub0, p_first = 0.0, 1.0
    for idx, r in store:
        k = r.land.shape[1]
        ok = r.ok & (r.w > 0)
        if stub == "node":
            p_fail[idx] = r.p_fail
            tail[idx] = r.tail
            keep = r.w
        else:  # the node's rows given that it does not stub; each landing's own stub next
            live, cond = np.isfinite(r.log_f), r.cond
            lumps = (r.w * ~r.ok).sum(axis=1)
            keep = r.keep
            extra[idx] = (r.w * cond[:, None] * r.s_land * r.ok).sum(axis=1)
            p_fail[idx] = np.where(live, np.minimum((lumps + r.p_low) * cond + extra[idx], 1.0), 1.0)
            tail[idx] = np.where(live, r.tail * cond, 0.0)
            if idx[0] == 0:
                stub0 = float(r.stub[0])
        if idx[0] == 0:
            p_first = float(r.p_fail[0])
        rows.append(np.repeat(idx, k).reshape(-1, k)[ok])
        lands.append(r.land[ok])
        ws.append(keep[ok])
    row, land, w = np.concatenate(rows), np.concatenate(lands), np.concatenate(ws)
    col, cw = onto(nodes, land, scale, z_star, spread)
    Q = sparse.coo_matrix(((w[:, None] * cw).ravel(), (np.repeat(row, cw.shape[1]), col.ravel())),
                          shape=(n, n)).tocsr()
    return Mesh(nodes, scale, Q, p_fail, tail, closed, rounds, maps, extra, stub0, p_first)


def onto(nodes, z, scale, z_star, spread: str = "nearest"):
    """``(index (m, c), weight (m, c))``: states ``z`` (rows) onto the mesh's ``nodes``, the
    weights summing to 1 (see :data:`SPREADS`)."""
    from scipy.spatial import cKDTree

    un, uz = (nodes - z_star) / scale, (z - z_star) / scale
    _, nn = cKDTree(un).query(uz, k=1)
    if spread == "nearest" or len(nodes) <= un.shape[1] + 1:
        return nn[:, None], np.ones((len(z), 1))
    from scipy.spatial import Delaunay

    d = un.shape[1]
    tri = Delaunay(un, qhull_options="Qbb Qc Q12 QJ")
    s = tri.find_simplex(uz)
    inside = s >= 0
    T = tri.transform[np.maximum(s, 0)]
    b = np.einsum("nij,nj->ni", T[:, :d], uz - T[:, d])
    bary = np.concatenate([b, 1.0 - b.sum(axis=1, keepdims=True)], axis=1)
    good = inside & np.all(bary >= -1e-9, axis=1)
    idx = np.where(good[:, None], tri.simplices[np.maximum(s, 0)], nn[:, None])
    wts = np.where(good[:, None], np.clip(bary, 0.0, None), np.eye(1, d + 1)[0][None, :])
    wts = wts / wts.sum(axis=1, keepdims=True)
    return idx, wts


# ----------------------------------------------------------------- bounded ground: the stub two strides ahead


BOUNDED = ("uniform",)
"""Grounds of bounded support, on which each node's probability that the stride after its
next one stubs is averaged over the landings the node stands for (:func:`cell_stubs`)."""
NEXT_STUB_ORDER = 8
"""Gauss nodes of the next stride's ``dh`` above the crossing in :func:`next_stubs` (the
integrand there is a smooth ramp; independent of ``MeshSettings.order``)."""
CROSSING_ITERATIONS = 6
"""Strides of regula falsi (Illinois) that locate where a landing's clearance crosses
``a`` (:func:`_crossing`)."""


def _crossing(params, z, a: float, xl, fl, xh, fh, failed, cfg: SimConfig, measured: bool):
    """Per row, the ground change ``dh`` in ``[xl, xh]`` at which the landing's clearance
    crosses ``a`` (``fl = c(xl) - a > 0 >= fh = c(xh) - a``), by
    :data:`CROSSING_ITERATIONS` strides of regula falsi (Illinois). A stride that fails
    counts as below ``a`` but has no clearance to interpolate: the step after it (and
    after ``failed``, where the stride at ``xh`` failed) bisects. Returns the lower end of
    the last bracket, so that the interval above it holds every ``dh`` whose landing can
    stub."""
    side = np.zeros(len(z), int)
    bis = np.asarray(failed, bool).copy()
    for _ in range(CROSSING_ITERATIONS):
        rf = np.clip(xl - fl * (xh - xl) / np.where(fh != fl, fh - fl, -1.0), xl, xh)
        x = np.where(bis, 0.5 * (xl + xh), rf)
        _, ok, cm = landings(params, z, x, cfg, measured)
        up = ok & (cm > a)
        fm = np.where(ok, cm - a, fh)
        fh = np.where(up & (side == 1), fh / 2, fh)
        fl = np.where(~up & (side == -1), fl / 2, fl)
        xl, fl = np.where(up, x, xl), np.where(up, fm, fl)
        xh, fh = np.where(up, xh, x), np.where(up, fh, fm)
        side = np.where(up, 1, -1)
        bis = ~ok
    return xl


def next_stubs(params: Params, z: np.ndarray, c: np.ndarray, ground: Ground, order: int = NEXT_STUB_ORDER,
               cfg: SimConfig = SimConfig(), measured: bool = False, strides: np.ndarray | None = None) -> np.ndarray:
    """Bounded (uniform) ground: at each apex state ``z[i]`` with foot clearance ``c[i]``
    [m] (``params``: one robot or one per row), the probability that the stride after
    its next one stubs, given that the next one does not: the ``order``-point rule of
    the next stride's ``dh`` on ``[d1, min(c, a)]``, each landing's stub probability
    ``(a - c') / 2a``, over ``F(min(c, a))``. Below ``d1`` (:func:`_crossing`) the next
    landing's clearance is above ``a`` and it cannot stub. One stride at ``min(c, a)``
    finds the states where this is not 0 (a higher step leaves the foot lower; a stride
    there that fails counts as one whose landing can stub), one at ``-a`` brackets
    ``d1``. The next stride's failures of other kinds are not counted here (the node's
    rows hold them). ``strides``: an int array of ``len(z)``, to which the one-stride
    maps each row took are added."""
    a = float(ground.scale)
    n = len(z)
    g = np.zeros(n)
    if strides is None:
        strides = np.zeros(n, int)
    if n == 0:
        return g
    top = np.minimum(c, a)
    _, ok_t, c_t = landings(params, z, top, cfg, measured)
    strides += 1
    cand = np.flatnonzero(~(ok_t & (c_t >= a)) & (top > -a))  # (a stride that fails counts as below a)
    if cand.size == 0:
        return g
    strides[cand] += 1 + order
    pc, zc, top_c = take(params, cand, n), z[cand], top[cand]
    _, ok_b, c_b = landings(pc, zc, np.full(cand.size, -a), cfg, measured)
    d1 = np.full(cand.size, -a)
    k = np.flatnonzero(ok_b & (c_b > a))
    if k.size:
        okt = ok_t[cand][k]
        f_t = np.where(okt, c_t[cand][k] - a, -a)
        d1[k] = _crossing(take(pc, k, cand.size), zc[k], a, np.full(k.size, -a), c_b[k] - a, top_c[k], f_t, ~okt,
                          cfg, measured)
        strides[cand[k]] += CROSSING_ITERATIONS
    dh, w = ground.rule(d1, top_c, order)  # (where the stride at -a fails too: the whole interval)
    idx = np.repeat(np.arange(cand.size), order)
    _, ok2, c2 = landings(take(pc, idx, cand.size), zc[idx], dh.ravel(), cfg, measured)
    s2 = np.where(ok2, np.exp(ground.log_sf(c2)), 0.0).reshape(cand.size, order)
    g[cand] = (w * s2).sum(axis=1) / np.maximum(ground.cdf(top_c), 1e-300)
    return g


def _landings_of(store):
    """A grown mesh's surviving landings: ``(source node, state, clearance, weight of
    landing there and not stubbing on the next stride)``, given the source's stride does
    not stub (``stub='landing'``)."""
    src, land, c_l, keep = [], [], [], []
    for idx, r in store:
        ok = r.ok & (r.w > 0)
        src.append(np.broadcast_to(idx[:, None], ok.shape)[ok])
        land.append(r.land[ok])
        c_l.append(r.c_land[ok])
        keep.append(r.keep[ok])
    return tuple(np.concatenate(v) for v in (src, land, c_l, keep))


def _visits(m: "Mesh", sub: np.ndarray) -> np.ndarray:
    """The expected visits to each node of ``sub`` (reachable, sorted, node 0 first) of a
    run from ``z*`` before it ends: ``v = e_0 (I - Q)^-1``; where that has no solution (no
    exit: the chain never fails), the quasi-stationary (there: stationary) distribution."""
    from scipy.sparse.linalg import splu

    A, Qs, exit_ = sub_system(m, sub)
    if np.any(exit_ > 0):
        try:
            e0 = np.zeros(len(sub))
            e0[0] = 1.0
            v = splu(A.T.tocsc()).solve(e0)
            if np.all(np.isfinite(v)):
                return np.maximum(v, 0.0)
        except RuntimeError:  # singular: a class of nodes whose exits underflow (float64)
            pass
    return _quasi_stationary(Qs)


def cell_stubs(params: Params, meshes: list, grown: list, ground: Ground, cfg: SimConfig = SimConfig(),
               measured: bool = False, spread: str = "nearest") -> list:
    """Bounded ground: each node's probability that the stride after its next one stubs
    (``Mesh.extra``), taken as the average over the landings the node stands for,
    weighted by how often a run from ``z*`` lands there before it ends (the chain's
    expected visits to the source node, :func:`_visits`, times the landing's weight), of
    each landing's own (:func:`next_stubs`); the node's rows are scaled to match. ``meshes``: one batch's
    :func:`assemble`-d chains, ``grown`` their :class:`Grown`, ``spread`` the landings'
    spreading onto the nodes (:data:`SPREADS`); the landings of all of them run as one
    batch; their one-stride maps are added to ``Mesh.maps``. A chain whose expected visits
    have no solution keeps its nodes' own probabilities, with a ``RuntimeWarning``.

    Why: near the noise below which the runner never fails, a failure is two strides of
    extreme ground: a rise of 0.95-1.0 ``a`` leaves the foot's clearance below ``a``, and
    the next rise stubs (Monte Carlo at a = 75 and 77 mm, every failure; the stride
    before is mostly a step down). The probability of that pair is nonzero only on a thin
    sliver of states at the edge of the reachable set, and grows steeply into it. Taken
    at the node, it was that of the node's own state for every landing put onto it, and
    the nodes at the edge of the mesh lie on its outer side (they are the landings that
    were farther than the threshold from every node): the chain failed 1.16 times as
    often as the same chain with this probability taken at each landing at a = 80 mm,
    2.1 times at 75 mm, and its MFPT fell as the threshold was halved, away from Monte
    Carlo (docs/mfpt.md#refinement)."""
    from scipy import sparse

    c = len(meshes)
    todo = []
    for i, (g, m) in enumerate(zip(grown, meshes)):
        src, land, c_l, keep = _landings_of(g.store[0])
        if len(src) == 0:
            continue
        sub = reachable(m.Q)
        visits = np.zeros(len(g.nodes))
        try:
            visits[sub] = _visits(m, sub)
        except Exception as e:  # noqa: BLE001 - no solution (ARPACK did not converge): the nodes' own stay
            warnings.warn(f"mfpt: configuration {i} of the batch keeps each node's own probability that the "
                          f"stride after its next one stubs (its expected visits have no solution: {e}); its "
                          "MFPT may be low near the noise below which it never fails", RuntimeWarning, stacklevel=2)
            continue
        mass = visits[src] * keep
        use = mass > 0
        todo.append((i, land[use], c_l[use], mass[use]))
    if not todo:
        return meshes
    owner = np.concatenate([np.full(len(t[1]), t[0]) for t in todo])
    strides = np.zeros(len(owner), int)
    g_land = next_stubs(take(params, owner, c), np.concatenate([t[1] for t in todo]),
                        np.concatenate([t[2] for t in todo]), ground, NEXT_STUB_ORDER, cfg, measured, strides)
    taken = np.bincount(owner, strides, c).astype(int)
    out, at = list(meshes), 0
    for i, land, _, mass in todo:
        gi, at = g_land[at:at + len(land)], at + len(land)
        m, g = meshes[i], grown[i]
        n = len(g.nodes)
        col, cw = onto(g.nodes, land, g.scale, g.nodes[0], spread)
        wm = (mass[:, None] * cw).ravel()
        tot = np.bincount(col.ravel(), wm, n)
        avg = np.bincount(col.ravel(), wm * np.repeat(gi, cw.shape[1]), n) / np.where(tot > 0, tot, 1.0)
        other = np.maximum(m.p_fail - m.extra, 0.0)  # failing strides of the node's own, and its lower tail
        live = (tot > 0) & (m.tail < 1.0)  # unexpanded nodes (tail 1) have no rows to scale
        extra = np.where(live, np.minimum(avg, np.maximum(1.0 - other - m.tail, 0.0)), m.extra)
        p_fail = np.where(live, np.minimum(other + extra, 1.0), m.p_fail)
        go, go_new = 1.0 - m.p_fail - m.tail, np.maximum(1.0 - p_fail - m.tail, 0.0)
        f = np.where(go > 0, go_new / np.where(go > 0, go, 1.0), 1.0)
        out[i] = m._replace(Q=(sparse.diags(f) @ m.Q).tocsr(), p_fail=p_fail, extra=extra, maps=m.maps + int(taken[i]))
    return out


# ----------------------------------------------------------------- solving the chain


class Result(NamedTuple):
    """:func:`solve` of one mesh."""

    mfpt: float  # strides from z* (a lower bound where not resolved; inf where never_fails)
    rate: float  # escape rate per stride, pi . (p_fail + tail)
    tail_mass: float  # the probability that a run from z* ends through the tail, not by failing
    never_fails: bool  # no node of the closed mesh can fail (bounded ground): mfpt = inf
    resolved: bool  # the MFPT is a value, not a bound (module docstring)
    nodes: int
    p_fail_star: float  # the probability that the first stride from z* fails
    m: np.ndarray  # MFPT from every node


def reachable(Q, start: int = 0) -> np.ndarray:
    """The nodes the chain ``Q`` (sparse) reaches from ``start``, sorted."""
    from scipy.sparse.csgraph import breadth_first_order

    return np.sort(breadth_first_order(Q, start, directed=True, return_predecessors=False))


def outflow_system(Qs, exit_: np.ndarray):
    """``I - Q`` (sparse CSC) of the sub-stochastic ``Qs``, its diagonal built from the
    outflows (the exit ``exit_`` and the transitions to the other nodes), not ``1 - Q_ii``:
    an exit far below float64's epsilon still counts."""
    from scipy import sparse

    off = Qs - sparse.diags(Qs.diagonal())
    return (sparse.diags(exit_ + np.asarray(off.sum(axis=1)).ravel()) - off).tocsc()


def sub_system(m: Mesh, sub: np.ndarray):
    """``(I - Q, Q, exit)`` of the chain ``m`` over the nodes ``sub`` (:func:`outflow_system`;
    ``exit`` the probability of failing or ending through the tail at each)."""
    Qs = m.Q.tocsr()[sub][:, sub].tocsr()
    exit_ = m.p_fail[sub] + m.tail[sub]
    return outflow_system(Qs, exit_), Qs, exit_


def solve(mesh: Mesh) -> Result:
    """The MFPT from ``z*`` (node 0), the escape rate and the flags of one mesh (see the
    module docstring)."""
    from scipy.sparse.linalg import splu

    Q = mesh.Q.tocsr()
    n = Q.shape[0]
    exit_ = mesh.p_fail + mesh.tail
    if mesh.closed and not np.any(exit_ > 0):
        return Result(float("inf"), 0.0, 0.0, True, True, n, 0.0, np.full(n, np.inf))
    m = np.full(n, np.inf)
    sub = reachable(Q)
    if not np.any(exit_[sub] > 0):  # no reachable exit above float64's smallest: a bound
        return Result(RESOLVABLE, 0.0, 0.0, False, False, n, mesh.p_first, m)
    A, Qs, _ = sub_system(mesh, sub)
    rhs = 1.0 + mesh.extra[sub]
    try:
        lu = splu(A)
        ms = lu.solve(rhs)
        dm = lu.solve(rhs - A @ ms)  # one step of iterative refinement: how far to trust it
        u = lu.solve(mesh.tail[sub])  # the probability of ending through the tail
    except RuntimeError:  # singular: a class of nodes whose exits underflow to 0 (float64)
        ms, dm, u = np.full(len(sub), np.inf), np.zeros(len(sub)), np.zeros(len(sub))
    ms = ms + dm
    m[sub] = ms
    m_star = float(mesh.stub0 + (1.0 - mesh.stub0) * ms[0])
    tail_share = float(np.clip((1.0 - mesh.stub0) * u[0], 0.0, 1.0))
    precise = bool(np.isfinite(m_star) and abs(dm[0]) <= 1e-6 * abs(ms[0]) and m_star >= 1.0 - 1e-9)
    try:
        pi = _quasi_stationary(Qs)
        rate = float(pi @ exit_[sub])
    except Exception:  # noqa: BLE001 - ARPACK did not converge
        rate = 1.0 / m_star if precise else 0.0
    resolved = bool(mesh.closed and precise and tail_share <= RESOLVE and m_star <= RESOLVABLE)
    if not precise:  # beyond float64's resolution: a bound, from the metastable rate
        m_star = min(1.0 / rate, RESOLVABLE) if rate > 0 else RESOLVABLE
    m_star = min(m_star, RESOLVABLE)  # beyond it, "at least RESOLVABLE"
    return Result(max(m_star, 1.0), rate, tail_share, False, resolved, n, mesh.p_first, m)


def _quasi_stationary(Q):
    """The leading left eigenvector of the sub-stochastic ``Q`` (Perron: non-negative),
    summing to 1: the quasi-stationary distribution."""
    from scipy.sparse import linalg

    n = Q.shape[0]
    if n <= 16:
        vals, vecs = np.linalg.eig(Q.toarray().T)
        v = np.real(vecs[:, int(np.argmax(np.abs(vals)))])
    else:
        _, vecs = linalg.eigs(Q.T.tocsr(), k=1, which="LM", maxiter=20000, tol=1e-13)
        v = np.real(vecs[:, 0])
    v = np.maximum(v * np.sign(v.sum() or 1.0), 0.0)
    return v / max(v.sum(), 1e-300)


def survival(mesh: Mesh, n_strides: int) -> np.ndarray:
    """The chain's survival curve from ``z*``: ``S[n]``, the probability of being alive
    after ``n`` strides, ``n = 0 .. n_strides``."""
    p = np.zeros(mesh.Q.shape[0])
    p[0] = 1.0 - mesh.stub0  # at the nodes, about to take a stride that does not stub
    out = [1.0]
    QT = mesh.Q.T.tocsr()
    for _ in range(int(n_strides)):
        out.append(float(p @ mesh.extra) + float((QT @ p).sum()))  # landed, stub next included
        p = QT @ p
    return np.asarray(out)
