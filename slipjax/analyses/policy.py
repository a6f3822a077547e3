"""The MFPT-optimal controller: a per-stride action chosen at each apex (Byl & Tedrake,
ICRA 2008, IJRR 2009), on the mesh of :mod:`slipjax.analyses.mesh`.

At every apex the runner chooses one of a discrete set of **actions**: a value of one
float parameter for the coming stride (the gain ``mu``, say, from ``0, 0.05, ..., 0.3``
s), from the apex state (the Markov state ``z`` of :mod:`slipjax.analyses.stability`). A
**policy** gives one action per mesh node; the runner takes the action of the node
nearest its apex state (in the mesh's scaled coordinates), as the chain does.

**The mesh** (:func:`optimal_policy`) is grown by reachability as for one gain
(:func:`slipjax.analyses.mesh.grow_nodes`), but every new node takes the quadrature's
strides under every action: the nodes are what any sequence of actions reaches from the
fixed gain's flat-ground fixed point ``z*``. Its units are per coordinate the smallest of
every action's own (:func:`policy_scale`), and no cell is wider than half the stride that
lands in it (``moving=True``, :data:`slipjax.analyses.mesh.KEEP_MOVING`): an action that
does not regulate a direction (``mu`` 0: the speed drifts) would otherwise be held still
by the graded cells far from ``z*``, and the policy would park the runner there. A
policy picks, per node, the rows of its action.

**The optimisation** is Howard's policy iteration on the chain with the stub probability
taken at the node (``stub='node'``: a Markov decision process whose transitions from a
node depend on that node's action only), each row averaged over the node and its nearest
neighbours (:data:`NEIGHBOURS`): the runner is anywhere in the node's cell, so an action
is judged by where it sends the states around the node (judged at the node alone, the
optimum exploits the mesh). It starts from the best constant action and alternates the
MFPT of the current policy, from ``(I - Q_pi) m = 1`` (sparse LU, the diagonal from the
outflows as in :func:`slipjax.analyses.mesh.solve`), with the greedy choice
``argmax_a 1 + Q_a m``. Each switch raises the MFPT from every node; it stops when no
action gains more than ``GAIN_TOL`` of the MFPT (at most ``MAX_ITERATIONS`` rounds). The
gain of an action is computed as ``1 + Q_a (m - M) - exit_a M`` with ``M = max m``, so that
an exit probability far below float64's ``1e-16`` still counts. On bounded ground a
policy that keeps the runner in a set of nodes without any failing stride is found first
(``never_fails``, :func:`_never_failing`).

**The policy's MFPT** is that of its chain with the stub probability taken at each
landing (``stub='landing'``, the default of a single gain, and what Monte Carlo sees),
under the action of the node it lands on, its rows averaged as in the optimisation. So
the reported MFPT, ``tail_mass``, ``never_fails`` and ``resolved`` mean what they mean for
one gain (:func:`slipjax.analyses.mesh.solve`). Every constant action is evaluated on the
same mesh as a single gain is, without the averaging (``constant``). Where the best
constant action's MFPT is at least the policy's, the policy is that constant action
(``improved`` False). :func:`monte_carlo` runs the policy: at every apex the nearest
node's action, then one stride onto fresh ground; ``slipjax mfpt --policy`` runs it
beside the chain and says whether they agree (:data:`AGREE`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import mesh as _mesh
from . import stability
from .mesh import (Mesh, MeshSettings, Result, Rows, grow_nodes, node_rows, onto, reachable,
                   scale_of, solve, strides, sub_system)
from ..model.ground import Ground
from ..model.params import Params, SimConfig, validate
from ..engine.runner import as_host

__all__ = ["Actions", "PolicyResult", "optimal_policy", "monte_carlo", "MAX_ITERATIONS",
           "POLICY_VARIABLES"]

MAX_ITERATIONS = 100
"""The most rounds of policy iteration (each one sparse LU of the mesh's chain)."""
NEIGHBOURS = 9
"""Policy iteration judges an action at a node by the average of its rows at the node and
its ``NEIGHBOURS - 1`` nearest nodes (about one either side in each of the 4 directions):
the runner is anywhere in the node's cell, not at the node. Judged at the node alone,
the optimum exploits the mesh. At the paper's point, Gaussian ground 50 mm, ``mu``
0.05:0.3:6, the chain claimed 117 strides where Monte Carlo of the same policy gave 80
(worse than holding ``mu`` 0.05: 94); with 9 neighbours 127 against 121 (5: 135 against
109). With ``mu`` 0:0.3:7: 221 against 195 (5: 229 against 198)."""
GAIN_TOL = 1e-12
"""An action replaces the current one only where it gains more than this fraction of the MFPT."""


class Actions(NamedTuple):
    """The actions a stride may take: values of one float parameter."""

    field: str
    values: np.ndarray

    def check(self, params: Params) -> "Actions":
        """Itself, checked against ``params`` (one robot): ``ValueError`` naming the
        parameter and what is allowed."""
        _mesh.check_chain_field(self.field, f"policy parameter {self.field!r}")
        v = np.asarray(self.values, float).ravel()
        if not (2 <= v.size <= 64) or not np.all(np.isfinite(v)):
            raise ValueError(f"policy {self.field}: need 2 to 64 finite values, got {v.size}")
        if len(np.unique(v)) != v.size:
            raise ValueError(f"policy {self.field}: values must be distinct")
        for x in v:
            validate(params._replace(**{self.field: float(x)}))
        return Actions(self.field, v)

    def params(self, params: Params) -> tuple:
        """One ``Params`` (one robot) per action."""
        return tuple(as_host(params._replace(**{self.field: float(x)}), 1) for x in self.values)


class PolicyResult(NamedTuple):
    """:func:`optimal_policy` of one robot."""

    actions: Actions
    action: np.ndarray  # (N,) the action index of every node
    result: Result  # the policy's chain (landing stubs): mfpt, rate, flags, ...
    constant: np.ndarray  # (A,) MFPT of holding each action, on the same mesh
    constant_resolved: np.ndarray  # (A,)
    fixed: Result  # the robot's own gain on its own mesh (slipjax.analyses.mfpt.mfpt)
    nodes: np.ndarray  # (N, d) the mesh's apex states; node 0 is the fixed gain's z*
    scale: np.ndarray  # (d,)
    closed: bool
    maps: int  # one-stride maps of the growth (every action)
    iterations: int  # rounds of policy iteration
    improved: bool  # the policy beats every constant action (else it is the best of them)

    @property
    def best_constant(self) -> int:
        """The index of the constant action with the longest MFPT."""
        return int(np.argmax(self.constant))

    def action_at(self, z: np.ndarray) -> np.ndarray:
        """The action index the policy takes at apex states ``z`` (rows): the nearest node's."""
        idx, _ = onto(self.nodes, np.atleast_2d(np.asarray(z, float)), self.scale, self.nodes[0], "nearest")
        return self.action[idx[:, 0]]


POLICY_VARIABLES = ("mfpt", "log10_mfpt", "rate", "tail_mass", "never_fails", "resolved", "nodes",
                    "mfpt_fixed", "resolved_fixed", "mfpt_best_constant", "best_constant", "improved",
                    "iterations", "mfpt_monte_carlo", "mfpt_monte_carlo_lo", "mfpt_monte_carlo_hi",
                    "monte_carlo_runs", "monte_carlo_strides", "monte_carlo_agrees")
"""The scalar variables of :func:`policy_dataset` (beside the per-node and per-action ones)."""
AGREE = 0.25
"""``monte_carlo_agrees``: the chain's MFPT within this fraction of Monte Carlo's estimate,
or inside its 95 % interval."""


# ----------------------------------------------------------------- the mesh of every action


class _Grown(NamedTuple):
    nodes: np.ndarray
    scale: np.ndarray
    store: list  # per action: [(idx, Rows)]
    closed: bool
    maps: int
    c_land: np.ndarray  # (A, A, N, order): clearance of action a's landings from node i under action b
    near: np.ndarray  # (A, N, order): the node each landing is nearest


def policy_scale(params, acts: Actions, ground, settings, cfg, measured, base: Mesh) -> np.ndarray:
    """The policy mesh's units: per coordinate the smallest of every action's own units
    (:func:`slipjax.analyses.mesh.scale_of` from the fixed gain's ``z*``, with the Floquet
    Jacobian of the action's own fixed point) and the fixed gain's. An action without
    regulation in some direction (``mu`` 0: the speed drifts) has units there of one
    stride's spread; in coarser units its strides would all land on the node they start
    from and the chain would never see the drift."""
    pa = acts.params(params)
    batch = Params(*(np.concatenate([np.atleast_1d(v) for v in vs]) for vs in zip(*pa)))
    fl = stability.floquet_batch(batch, cfg, measured=measured)
    z_star = base.nodes[0]
    rows = node_rows(batch, np.tile(z_star, (len(pa), 1)), ground, settings.order, settings.bisect, cfg, measured)
    phys = np.asarray(stability.scales(as_host(params, 1), measured), float).ravel()
    scale = np.asarray(base.scale, float).copy()
    for a in range(len(pa)):
        r = Rows(*(v[a:a + 1] for v in rows))
        ok = bool(fl.exists[a])
        jac = np.asarray(fl.jacobian[a], float) if ok else np.full((len(z_star),) * 2, np.nan)
        rho = float(fl.rho[a]) if ok else np.nan
        scale = np.minimum(scale, scale_of(z_star, jac, rho, r, ground, phys))
    return scale


def _grow(params, acts: Actions, ground, settings, cfg, measured, base: Mesh, progress=None) -> _Grown:
    z_star = base.nodes[:1]
    rho = np.zeros(1)
    scale = policy_scale(params, acts, ground, settings, cfg, measured, base)
    g = grow_nodes(as_host(params, 1), z_star, np.zeros((1,) + (z_star.shape[1],) * 2), rho, ground, settings,
                   cfg, measured, progress, actions=acts.params(params), scale=scale[None],
                   moving=True)[0]
    n, d = g.nodes.shape
    n_act = len(acts.values)
    order = g.store[0][0][1].land.shape[1]
    land = np.full((n_act, n, order, d), np.nan)
    for a in range(n_act):
        for idx, r in g.store[a]:
            land[a, idx] = r.land
    flat = land.reshape(-1, d)
    fin = np.all(np.isfinite(flat), axis=1)
    near = np.zeros(len(flat), int)
    if fin.any():
        near[fin] = onto(g.nodes, flat[fin], g.scale, g.nodes[0], "nearest")[0][:, 0]
    c_land = np.full((n_act, len(flat)), -np.inf)
    for b, pb in enumerate(acts.params(params)):
        if fin.any():
            c_land[b, fin] = _mesh.clearances(pb, flat[fin], measured)
    return _Grown(g.nodes, g.scale, g.store, g.closed, g.maps, c_land.reshape(n_act, n_act, n, order),
                  near.reshape(n_act, n, order))


def _chain_of(gr: _Grown, pi: np.ndarray, ground: Ground, spread: str, stub: str) -> Mesh:
    """The chain of policy ``pi`` (one action per node): each node's rows of its action,
    with ``stub='landing'`` each landing's stub probability under the action of the node
    it lands on."""
    store = []
    for a, rounds in enumerate(gr.store):
        for idx, r in rounds:
            sel = pi[idx] == a
            if not sel.any():
                continue
            i = idx[sel]
            r = Rows(*(v[sel] for v in r))
            if stub == "landing":
                nxt = pi[gr.near[a, i]]  # (k, order) the next action of every landing
                c = np.take_along_axis(gr.c_land[:, a, i], nxt[None], 0)[0]
                r = r._replace(s_land=np.where(r.ok, np.exp(ground.log_sf(c)), 0.0))
            store.append((i, r))
    store.sort(key=lambda t: int(t[0][0]))  # node 0 first: assemble reads z*'s first stride there
    return _mesh.assemble(gr.nodes, gr.scale, store, gr.closed, 0, gr.maps, gr.nodes[0], spread, stub)


def _restrict(m: Mesh, sub: np.ndarray) -> Mesh:
    """The chain over the nodes ``sub`` (sorted, holding node 0, closed under ``m.Q``)."""
    return m._replace(nodes=m.nodes[sub], Q=m.Q[sub][:, sub].tocsr(), p_fail=m.p_fail[sub],
                      tail=m.tail[sub], extra=m.extra[sub])


def evaluate(gr: _Grown, pi: np.ndarray, ground: Ground, settings: MeshSettings, W=None) -> Result:
    """The MFPT of policy ``pi`` from ``z*`` (:func:`slipjax.analyses.mesh.solve` of its chain
    over the nodes it reaches), ``m`` over every node (inf where it does not reach). ``W``:
    the chain's rows averaged over each node's neighbours (:func:`_smoothed`) first."""
    chain = _chain_of(gr, pi, ground, settings.spread, "landing")
    if W is not None:
        chain = _smoothed(chain, W)
    sub = reachable(chain.Q)
    r = solve(_restrict(chain, sub))
    m = np.full(len(pi), np.inf)
    m[sub] = r.m
    return r._replace(m=m, nodes=len(gr.nodes))


# ----------------------------------------------------------------- policy iteration


def _smoothed(chain: Mesh, W) -> Mesh:
    """The chain whose every row is the ``W``-average (row-stochastic) of ``chain``'s rows:
    an action judged by where it sends the states around a node, not at the node alone."""
    return chain._replace(Q=(W @ chain.Q).tocsr(), p_fail=W @ chain.p_fail, tail=W @ chain.tail,
                          extra=W @ chain.extra)


def _neighbours(nodes, scale, k: int):
    """Row-stochastic ``(N, N)``: equal weights on each node's ``k`` nearest nodes (itself
    among them), in scaled coordinates."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    u = (nodes - nodes[0]) / scale
    k = min(k, len(u))
    _, nn = cKDTree(u).query(u, k=k)
    nn = np.asarray(nn).reshape(len(u), k)
    return sparse.csr_matrix((np.full(nn.size, 1.0 / k), (np.repeat(np.arange(len(u)), k), nn.ravel())),
                             shape=(len(u), len(u)))


def _iterate(chains: list, pi: np.ndarray, sub: np.ndarray):
    """Howard's policy iteration over the nodes ``sub`` (every node any action reaches),
    node-stub chains ``chains`` (one per action), from policy ``pi``. Returns
    ``(pi, rounds)``."""
    from scipy import sparse
    from scipy.sparse.linalg import splu

    systems = [sub_system(c, sub) for c in chains]
    n_act = len(chains)
    rows = np.arange(len(sub))
    p = pi[sub].copy()
    it = 0
    for it in range(1, MAX_ITERATIONS + 1):
        # the current policy's I - Q: each row from its action's system
        pick = [sparse.diags((p == a).astype(float)) @ systems[a][0] for a in range(n_act)]
        A = sum(pick[1:], pick[0]).tocsc()
        try:
            msol = splu(A).solve(np.ones(len(sub)))
        except RuntimeError:  # singular: a class that never fails under p (handled by the caller)
            break
        if not np.all(np.isfinite(msol)):
            break
        big = float(np.max(msol))
        gains = np.stack([1.0 + Qs @ (msol - big) - exit_ * big for _, Qs, exit_ in systems])
        cur = gains[p, rows]
        best = np.argmax(gains, axis=0)
        switch = gains[best, rows] > cur + GAIN_TOL * max(big, 1.0)
        if not switch.any():
            break
        p = np.where(switch, best, p)
    out = pi.copy()
    out[sub] = p
    return out, it


def _never_failing(chains: list, sub: np.ndarray, default: int):
    """Where some policy never fails (bounded ground): ``(policy over sub or None)``. The
    safe set is the largest set of nodes with an action that has no exit and stays in it;
    a node that can reach it takes an action that leads there."""
    n_act = len(chains)
    exits = [c.p_fail + c.tail for c in chains]
    safe = np.zeros(len(chains[0].nodes), bool)
    safe[sub] = True
    while True:
        ok_any = np.zeros_like(safe)
        for a in range(n_act):
            Q = chains[a].Q
            out = np.asarray(Q.multiply(~safe[None, :]).sum(axis=1)).ravel()  # mass leaving the set
            ok_any |= safe & (exits[a] == 0) & (out == 0) & (np.asarray(Q.sum(axis=1)).ravel() > 0)
        if np.array_equal(ok_any, safe):
            break
        safe = ok_any
    if not safe.any():
        return None
    pi = np.full(len(safe), default)
    for a in reversed(range(n_act)):  # in the safe set: the first action that stays in it
        Q = chains[a].Q
        out = np.asarray(Q.multiply(~safe[None, :]).sum(axis=1)).ravel()
        pi[safe & (exits[a] == 0) & (out == 0)] = a
    reach = safe.copy()
    while True:  # backwards: an action with some mass into the set reached so far
        grew = False
        for a in range(n_act):
            into = np.asarray(chains[a].Q.multiply(reach[None, :]).sum(axis=1)).ravel() > 0
            new = into & ~reach
            if new.any():
                pi[new] = a
                reach |= new
                grew = True
        if not grew:
            break
    return pi


def optimal_policy(params: Params, ground: Ground, actions: Actions, settings: MeshSettings = MeshSettings(), *,
                   cfg: SimConfig = SimConfig(), measured: bool | None = None, progress=None) -> PolicyResult:
    """The MFPT-optimal policy of one robot on stochastic ground over ``actions`` (see the
    module docstring), with its MFPT, every constant action's and the robot's own gain's
    (its own mesh, :func:`slipjax.analyses.mfpt.mfpt`)."""
    from . import mfpt as _mfpt

    params = validate(params)
    ground = ground.check()
    acts = actions.check(params)
    settings = _mfpt.check_settings(settings, ground)
    measured = stability.layout(params, measured)
    base, rho = _mfpt.chain_and_rho(params, ground, settings, cfg, measured)
    if rho >= 1.0:
        settings = _mfpt.unstable_settings(settings)
    fixed = solve(base)
    fixed = fixed._replace(resolved=fixed.resolved and rho < 1.0)
    gr = _grow(params, acts, ground, settings, cfg, measured, base, progress)
    n_act, n = len(acts.values), len(gr.nodes)
    node_chains = [_chain_of(gr, np.full(n, a), ground, settings.spread, "node") for a in range(n_act)]
    const = [evaluate(gr, np.full(n, a), ground, settings) for a in range(n_act)]
    constant = np.array([r.mfpt for r in const])
    best = int(np.argmax(constant))
    union = sum((c.Q for c in node_chains[1:]), node_chains[0].Q).tocsr()
    sub = reachable(union)
    safe_pi = _never_failing(node_chains, sub, best)
    if safe_pi is not None:  # never fails: judged on the node-exact chain, where exits are exactly 0
        pi, it, W = safe_pi, 0, None
    else:
        W = _neighbours(gr.nodes, gr.scale, NEIGHBOURS)
        pi, it = _iterate([_smoothed(c, W) for c in node_chains], np.full(n, best), sub)
    res = evaluate(gr, pi, ground, settings, W)
    improved = bool(res.mfpt > constant[best] or (res.never_fails and not const[best].never_fails))
    if not improved:  # the node-stub optimum does not beat the best constant action's landing-stub MFPT
        pi, res = np.full(n, best), const[best]
    return PolicyResult(acts, pi, res, constant, np.array([r.resolved for r in const]), fixed, gr.nodes,
                        gr.scale, gr.closed, gr.maps, it, improved)


# ----------------------------------------------------------------- Monte Carlo of a policy


def monte_carlo(params: Params, ground: Ground, policy: PolicyResult, n_runs: int = 1024,
                n_strides: int = 1000, *, seed: int = 0, cfg: SimConfig = SimConfig(),
                measured: bool | None = None, progress: bool = False):
    """``n_runs`` runs of the policy from ``z*`` (``policy.nodes[0]``), ``n_strides``
    strides each: at every apex the action of the nearest node, then one stride onto
    ground ``dh`` higher (drawn i.i.d.). Returns a :class:`slipjax.analyses.mfpt.MonteCarlo`."""
    from ..engine.progress import bar as progress_bar
    from .mfpt import MonteCarlo, censored_mean

    params = validate(params)
    ground = ground.check()
    measured = stability.layout(params, measured)
    acts = policy.actions
    rng = np.random.default_rng(seed)
    z = np.broadcast_to(policy.nodes[0], (n_runs, policy.nodes.shape[1])).copy()
    alive = np.ones(n_runs, bool)
    fail = np.full(n_runs, n_strides + 1)
    base = as_host(params, 1)
    bar = progress_bar(progress, n_strides, "strides", "strides", smoothing=0.1)
    for s in range(n_strides):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        dh = ground.draw(rng, (n_runs,))[idx]
        a = policy.action_at(z[idx])
        p = as_host(base, idx.size)._replace(**{acts.field: acts.values[a]})
        zn, ok = strides(p, z[idx], dh, cfg, measured)
        z[idx] = np.where(ok[:, None], zn, z[idx])
        fail[idx[~ok]] = s + 1
        alive[idx[~ok]] = False
        bar.update(1)
    bar.close()
    est, ci, d = censored_mean(fail, n_strides)
    return MonteCarlo(fail, n_strides, est, ci, d)


# ----------------------------------------------------------------- the file


def agrees(chain: float, mc) -> int:
    """1 where the chain's MFPT agrees with Monte Carlo's (:data:`AGREE`), 0 where not, -1
    where Monte Carlo cannot tell (no failure seen, or none run)."""
    if mc is None or mc.failures == 0:
        return -1
    lo, hi = mc.ci
    return int(abs(chain / mc.mfpt - 1.0) <= AGREE or lo <= chain <= hi)


def policy_dataset(params: Params, ground: Ground, res: PolicyResult, settings: MeshSettings = MeshSettings(), *,
                   cfg: SimConfig = SimConfig(), mc=None):
    """:func:`optimal_policy`'s result as an :class:`xarray.Dataset`: per node (dimension
    ``node``) its apex state ``state`` (``component``: :data:`slipjax.analyses.stability.STATE_NAMES`),
    the action it takes (``action``, index, and ``action_value``) and the policy's MFPT
    from it (``m``, inf where the policy does not reach); per action (dimension
    ``action_index``) the MFPT of holding it (``mfpt_constant``, ``resolved_constant``);
    the scalars :data:`POLICY_VARIABLES`, with ``mc`` (a
    :class:`slipjax.analyses.mfpt.MonteCarlo` of the policy, :func:`monte_carlo`) or NaN.
    Attributes: the configuration as in :func:`slipjax.analyses.mfpt.mfpt_dataset`, and
    the policy's parameter (``policy_parameter``)."""
    import xarray as xr

    from ..model.records import PARAM_UNITS
    from .mfpt import UNITS, config_attrs

    settings = settings.check(ground)
    r, acts = res.result, res.actions
    d = res.nodes.shape[1]
    best = res.best_constant
    mfpt = float(r.mfpt)
    scalars = dict(
        mfpt=mfpt, log10_mfpt=float(np.log10(mfpt)) if mfpt > 0 else -1.0, rate=float(r.rate),
        tail_mass=float(r.tail_mass), never_fails=int(r.never_fails), resolved=int(r.resolved), nodes=len(res.nodes),
        mfpt_fixed=float(res.fixed.mfpt), resolved_fixed=int(res.fixed.resolved),
        mfpt_best_constant=float(res.constant[best]), best_constant=float(acts.values[best]),
        improved=int(res.improved), iterations=int(res.iterations),
        mfpt_monte_carlo=float(mc.mfpt) if mc is not None else np.nan,
        mfpt_monte_carlo_lo=float(mc.ci[0]) if mc is not None else np.nan,
        mfpt_monte_carlo_hi=float(mc.ci[1]) if mc is not None else np.nan,
        monte_carlo_runs=int(len(mc.fail_stride)) if mc is not None else 0,
        monte_carlo_strides=int(mc.n_strides) if mc is not None else 0,
        monte_carlo_agrees=agrees(mfpt, mc))
    assert tuple(scalars) == POLICY_VARIABLES
    unit = PARAM_UNITS.get(acts.field, "")
    # the chain's own variables in the map's units (mfpt.UNITS); the policy's in strides or 1
    units = {**UNITS, "best_constant": unit}
    data = {k: xr.Variable((), v, attrs={"units": units.get(k, "strides" if k.startswith("mfpt_") else "1")})
            for k, v in scalars.items()}
    data.update(
        state=xr.Variable(("node", "component"), res.nodes, attrs={"units": ", ".join(stability.STATE_UNITS[:d])}),
        action=xr.Variable(("node",), res.action.astype(np.int32), attrs={"units": "1"}),
        action_value=xr.Variable(("node",), acts.values[res.action], attrs={"units": unit}),
        m=xr.Variable(("node",), np.asarray(r.m, float), attrs={"units": "strides"}),
        mfpt_constant=xr.Variable(("action_index",), res.constant, attrs={"units": "strides"}),
        resolved_constant=xr.Variable(("action_index",), res.constant_resolved.astype(np.int32), attrs={"units": "1"}))
    ds = xr.Dataset(data, coords=dict(component=list(stability.STATE_NAMES[:d]),
                                      action_values=("action_index", acts.values)))
    attrs, _ = config_attrs(params, 1, ground, settings, cfg)
    ds.attrs.update(attrs, policy_parameter=acts.field, scale_units=res.scale.tolist(),
                    neighbours=NEIGHBOURS, maps=int(res.maps), closed=int(res.closed),
                    method="MFPT-optimal policy: Howard's policy iteration on the chain of a mesh grown "
                           "under every action (Byl & Tedrake 2009; slipjax.analyses.policy)")
    return ds
