"""Tuning: minimise the closed-loop objective over chosen parameters with optax.

The objective is :mod:`slipjax.analyses.gradients`' (mean squared relative apex-height and speed
error over a batch of terrains and ``N`` strides, a fixed cost per missing apex). A
:class:`~slipjax.analyses.gradients.Problem` names the parameters to tune; :func:`tune` runs an
optax optimiser (default ``optax.adam`` after ``optax.clip_by_global_norm``) on them.

Bounds. Each tuned parameter ``p`` is optimised through an unconstrained ``z``:

- ``scale="linear"``: ``p = lo + (hi - lo) * sigmoid(z)``;
- ``scale="log"`` (positive scale parameters: ``m``, ``k``, ``dt_imp``):
  ``p = exp(log lo + (log hi - log lo) * sigmoid(z))``, so a step in ``z`` changes ``p``
  by a fraction, not by an amount.

``p`` never leaves ``[lo, hi]`` (for any finite ``z``; in floating point the ends are
reached only when ``sigmoid`` saturates, ``|z| > 37``). The start must lie strictly
inside. Default bounds (:data:`DEFAULT_BOUNDS`, user-overridable per parameter):

=========  ===============  ======  ====================================================
name       bounds           scale   why
=========  ===============  ======  ====================================================
m          5 .. 100 kg      log     a small to a human-scale runner
k          1000 .. 40000 N  log     stance time pi sqrt(m/k) 0.48 .. 0.08 s at 23.6 kg;
           /m                       also sizes the bounded loops of reverse mode
c          0 .. 200 N s/m   linear  damping ratio 0 .. ~0.27 at the paper's m, k
r0         0.3 .. 1.2 m     linear  leg rest length (r0 >= apex height stubs: a failure)
g          1 .. 30 m/s^2    linear  (environment; tunable only for experiments)
mu         0 .. 0.5 s       linear  Eq. 7 gain: mu > 0 is the stabilising sign; the paper
                                    robot falls at 2.8 m/s for mu above ~0.28 s
y_des      0.3 .. 2 m       linear  a target of the objective: tuning it redefines e_h
xd_des     0 .. 10 m/s      linear  a target too (redefines e_v)
x0         -100 .. 100 m    linear  initial condition
y0         0.3 .. 2 m       linear  initial condition
vx0        0 .. 10 m/s      linear  initial condition
theta_td   -1.2 .. 1.2 rad  linear  touchdown angle of the fixed controller
dt_imp     1e-4 .. 0.05 s   log     RIC impulse duration
=========  ===============  ======  ====================================================

Gradient. ``mode="forward"`` (``jax.jacfwd`` through the ``while`` loops; the better
choice for a handful of parameters) by default; ``mode="reverse"`` runs bounded,
checkpointed loops whose trip counts are sized once from the bounds (softest ``k``,
heaviest ``m``, longest ``dt_imp`` allowed), so the compiled function is reused at every
step. Samples that hit that bound have status ``trip_limit``: they count as failed
(cost ``fail_penalty`` per missing apex), and every step records how many there were.

Steps. Step 0 evaluates the start. Step ``s`` (1 .. ``steps``) applies one optimiser
update with the gradient of step ``s - 1`` and evaluates the objective and its gradient
at the new point, so a run of ``steps`` steps has ``steps + 1`` history rows. The result
(``theta_final``) is the point of lowest training loss in the history.

Early stopping: stop when the training loss has not improved on the best so far by a
relative ``min_rel_improvement`` for ``patience`` steps (``patience=0``: never).

Checkpointing. With ``checkpoint=PATH`` the state (step, ``z``, the optimiser state
flattened with ``jax.tree_util``, the history with its gradients, and a fingerprint of
the problem and the optimiser settings) is written atomically to ``PATH`` after every
step. A later call with the same problem and settings resumes from it and gives the
same result as an uninterrupted run, bit for bit; a checkpoint of a different tuning
is refused (:class:`CheckpointMismatch`) unless ``overwrite=True``. ``steps``,
``patience`` and ``min_rel_improvement`` are not part of the fingerprint: a finished run
can be continued with more steps.
"""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import edge, store
from . import gradients as G
from ..model import scenarios
from ..model import terrain as T
from ..model.integrate import simulate
from ..engine.progress import bar as progress_bar
from ..model.records import OK
from ..model.params import RANGES, Params, SimConfig, impulse_for, validate
from ..engine.runner import as_host, terrain_arrays

KINDS = T.TRAINING_KINDS
RANDOM_KINDS = T.RANDOM_KINDS
OPTIMIZERS = ("adam", "adamw", "sgd", "rmsprop")
CHECKPOINT_FORMAT = "slipjax-tune-checkpoint"
CHECKPOINT_VERSION = 1


class Bound(NamedTuple):
    """Bounds of one tuned parameter: ``lo < p < hi``, mapped from ``z`` on ``scale``
    (``"linear"`` or ``"log"``; see the module docstring)."""

    lo: float
    hi: float
    scale: str = "linear"


DEFAULT_BOUNDS: dict[str, Bound] = {
    "m": Bound(5.0, 100.0, "log"),
    "k": Bound(1000.0, 40000.0, "log"),
    "c": Bound(0.0, 200.0),
    "r0": Bound(0.3, 1.2),
    "g": Bound(1.0, 30.0),
    "mu": Bound(0.0, 0.5),
    "y_des": Bound(0.3, 2.0),
    "xd_des": Bound(0.0, 10.0),
    "x0": Bound(-100.0, 100.0),
    "y0": Bound(0.3, 2.0),
    "vx0": Bound(0.0, 10.0),
    "theta_td": Bound(-1.2, 1.2),
    "dt_imp": Bound(1e-4, 0.05, "log"),
}
assert set(DEFAULT_BOUNDS) == set(G.TUNABLE)


class CheckpointMismatch(ValueError):
    """The checkpoint file belongs to a different tuning (or is unreadable)."""


# ------------------------------------------------------------------------------ bounds


def check_bound(name: str, bound: Bound) -> Bound:
    """Validate ``bound`` for parameter ``name`` (inside the parameter's allowed range)."""
    if name not in DEFAULT_BOUNDS:
        raise ValueError(f"cannot tune {name!r}; tunable: {', '.join(G.TUNABLE)}")
    lo, hi, scale = float(bound[0]), float(bound[1]), (bound[2] if len(bound) > 2 else "linear")
    if scale not in ("linear", "log"):
        raise ValueError(f"bound of {name}: scale must be linear or log; got {scale!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"bound of {name}: need finite lo < hi; got {lo:g}:{hi:g}")
    if scale == "log" and lo <= 0:
        raise ValueError(f"bound of {name}: a log scale needs lo > 0; got {lo:g}")
    r_lo, r_hi, lo_inc, hi_inc = RANGES[name]
    if lo < r_lo or (lo == r_lo and not lo_inc) or hi > r_hi or (hi == r_hi and not hi_inc):
        from ..model.params import describe_range

        raise ValueError(f"bound of {name} {lo:g}:{hi:g} leaves the allowed range "
                         f"{describe_range(name)}")
    return Bound(lo, hi, scale)


def resolve_bounds(names: Sequence[str], overrides: Mapping[str, Sequence] | None = None
                   ) -> tuple[Bound, ...]:
    """The bounds of ``names``: :data:`DEFAULT_BOUNDS`, with ``overrides`` (name ->
    ``(lo, hi)`` or ``(lo, hi, scale)``; a 2-tuple keeps the default scale) applied."""
    overrides = dict(overrides or {})
    extra = set(overrides) - set(names)
    if extra:
        raise ValueError(f"bounds given for parameter(s) not tuned: {', '.join(sorted(extra))}")
    out = []
    for n in names:
        if n not in DEFAULT_BOUNDS:
            raise ValueError(f"cannot tune {n!r}; tunable: {', '.join(G.TUNABLE)}")
        b = overrides.get(n, DEFAULT_BOUNDS[n])
        if len(b) == 2:
            b = (b[0], b[1], DEFAULT_BOUNDS[n].scale)
        out.append(check_bound(n, Bound(*b)))
    return tuple(out)


def _sigmoid(z):
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z, float)))


def _ends(b: Bound):
    return (math.log(b.lo), math.log(b.hi)) if b.scale == "log" else (b.lo, b.hi)


def from_z(bounds: Sequence[Bound], z) -> np.ndarray:
    """Parameter values of unconstrained ``z`` (one per bound); always within bounds."""
    z = np.asarray(z, float)
    out = np.empty_like(z)
    for i, b in enumerate(bounds):
        a, c = _ends(b)
        v = a + (c - a) * _sigmoid(z[i])
        out[i] = min(max(math.exp(v) if b.scale == "log" else v, b.lo), b.hi)
    return out


def dp_dz(bounds: Sequence[Bound], z) -> np.ndarray:
    """Derivative of :func:`from_z`, elementwise."""
    z = np.asarray(z, float)
    p = from_z(bounds, z)
    out = np.empty_like(z)
    for i, b in enumerate(bounds):
        a, c = _ends(b)
        s = _sigmoid(z[i])
        d = (c - a) * s * (1.0 - s)
        out[i] = d * p[i] if b.scale == "log" else d
    return out


def to_z(bounds: Sequence[Bound], p) -> np.ndarray:
    """Inverse of :func:`from_z`; ``p`` must lie strictly inside its bounds."""
    p = np.asarray(p, float)
    out = np.empty_like(p)
    for i, b in enumerate(bounds):
        if not (b.lo < p[i] < b.hi):
            raise ValueError(f"start {p[i]:g} is not strictly inside the bounds "
                             f"{b.lo:g}:{b.hi:g}")
        a, c = _ends(b)
        u = ((math.log(p[i]) if b.scale == "log" else p[i]) - a) / (c - a)
        out[i] = math.log(u) - math.log1p(-u)
    return out


# -------------------------------------------------------------------------- data sets


def parse_seeds(text: str) -> range:
    """A half-open seed range ``"A:B"`` (``"0:8"`` is seeds 0..7); ``ValueError`` if
    malformed or empty."""
    a, sep, b = str(text).partition(":")
    try:
        if not sep or ":" in b:
            raise ValueError
        lo, hi = int(a.strip()), int(b.strip())
    except ValueError:
        raise ValueError(f"seed range {text!r} is malformed: need A:B with integers "
                         f"0 <= A < B (half-open, 0:8 is eight seeds)") from None
    if lo < 0:
        raise ValueError(f"seed range {text!r}: seeds must be >= 0")
    if hi <= lo:
        raise ValueError(f"seed range {text!r} is empty: need A < B (half-open)")
    return range(lo, hi)


def training_set(kind: str, seeds: Sequence[int], params: Params, n_strides: int,
                 amplitude: float = 0.02) -> T.Terrain:
    """A batch of terrains: one per seed for ``rough-smooth``/``rough`` (amplitude [m],
    long enough for ``n_strides``: :func:`slipjax.model.scenarios.reach`), or the named
    scenario's single terrain for the other kinds (seeds unused)."""
    if kind not in KINDS:
        raise ValueError(f"terrain must be one of {', '.join(KINDS)}; got {kind!r}")
    x_max = scenarios.reach(params, n_strides)
    if kind in RANDOM_KINDS:
        return T.stack([T.build(kind, seed=int(s), amplitude=amplitude, x_max=x_max) for s in seeds])
    return T.stack([scenarios.get(kind, n_strides).terrain])


def make_problem(names: Sequence[str], params: Params, kind: str, seeds: Sequence[int],
                 n_strides: int, *, amplitude: float = 0.02, cfg: SimConfig | None = None,
                 weights: G.Weights = G.Weights()) -> G.Problem:
    """The objective over :func:`training_set` with ``params`` broadcast over the batch."""
    cfg = SimConfig(n_strides=n_strides) if cfg is None else cfg._replace(n_strides=n_strides)
    return G.problem(names, params, training_set(kind, seeds, params, n_strides, amplitude), cfg,
                     weights)


def evaluate(prob: G.Problem, theta, like: G.Problem | None = None) -> float:
    """The objective of ``prob`` at ``theta`` (parameter values, in ``prob.names`` order).

    ``like``: the problem a forward-mode tuning ran (:func:`tune`). Where ``prob`` has its
    settings and array shapes (a held-out set of as many terrains as the training set),
    the value comes from that compiled forward-mode program, its gradient unused, instead
    of compiling the value program for it: one program fewer to trace and compile (about
    5 s of a fresh ``slipjax tune`` at its defaults), the same value to rounding."""
    theta = np.asarray(theta, float)
    if like is not None and _same_program(prob, like):
        return float(G.value_and_grad(prob, theta, mode="forward")[0][0])
    return float(G.value(prob, theta)[0])


def _same_program(a: G.Problem, b: G.Problem) -> bool:
    """Whether two problems run through one compiled program: the same static settings and
    the same shapes and dtypes of their arrays."""
    static = ("names", "cfg", "weights", "batched_terrain", "objective")
    if any(getattr(a, f) != getattr(b, f) for f in static):
        return False
    arrays = lambda q: (q.base, q.terrain, q.h)  # noqa: E731
    ta, tb = jax.tree_util.tree_structure(arrays(a)), jax.tree_util.tree_structure(arrays(b))
    shapes = lambda q: [(np.shape(x), np.dtype(x.dtype)) for x in jax.tree_util.tree_leaves(arrays(q))]  # noqa: E731
    return ta == tb and shapes(a) == shapes(b)


def _sample_loss(p, ter, cfg: SimConfig, weights: G.Weights):
    """One sample's objective and status, without derivatives (for :func:`grid_loss`)."""
    rec = simulate(p, ter, cfg)
    return G.sample_loss(rec, p, weights), rec.status


def grid_loss(names, points, params: Params, terrain: T.Terrain, cfg: SimConfig,
              weights: G.Weights = G.Weights(), *, chunk: int | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """The objective at each of ``points`` over the batch ``terrain``, without gradients.

    ``names``: one parameter name, or a sequence of them; ``points``: ``(n_points,)`` values
    for one name, or ``(n_points, n_names)``. Every point is run on every terrain (the
    outer product, ``n_points * n_terrains`` samples) in calls of :func:`slipjax.engine.edge.lanes_for`
    samples (at most ``chunk``) on the local devices in turn (:func:`slipjax.engine.edge.spread`:
    one compilation). Other
    parameters come from ``params``. Returns ``(loss (n_points,), status (n_points,
    n_terrains))``: the same mean as :func:`evaluate` at each point.
    """
    names = (names,) if isinstance(names, str) else tuple(names)
    pts = np.asarray(points, float).reshape(-1, len(names))
    t = [np.asarray(a) for a in terrain]
    if t[0].ndim == 1:
        t = [a[None] for a in t]
    nt, npt = t[0].shape[0], pts.shape[0]
    n = npt * nt
    p = params._replace(**{nm: np.repeat(pts[:, i], nt) for i, nm in enumerate(names)})
    p = as_host(validate(p), n)
    ter = jax.tree_util.tree_map(np.asarray, terrain_arrays(T.Terrain(*(np.tile(a, (npt, 1)) for a in t)), n))
    # the one dispatch: calls of one device's lanes on the local devices in turn
    n_dev = len(jax.local_devices())
    fn = edge.spread(_sample_loss, (impulse_for(p, cfg), weights), n_dev)
    size = edge.lanes_for(max(2, n), n_dev, cfg.n_strides)
    losses, status = edge.map_chunks(fn, (p, ter), n, size if chunk is None else max(1, min(int(chunk), size)))
    return losses.reshape(npt, nt).mean(axis=1), status.reshape(npt, nt)


# ---------------------------------------------------------------------------- tuning


class TuneResult(NamedTuple):
    """The outcome of :func:`tune`.

    Attributes:
        names: the tuned parameters.
        bounds: their :class:`Bound` s.
        history: dict of lists, one entry per step 0..``steps_done``: ``step``, ``loss``
            (training objective), ``params`` (dict name -> values), ``grad`` (dict name ->
            d loss / d parameter), ``failed`` (samples not ``ok``), ``trip_limit``
            (samples with status ``trip_limit``).
        theta_initial, theta_final, theta_last: parameter values at the start, at the
            lowest training loss (``best_step``), and at the last step.
        train_loss_initial, train_loss_final: the training objective at the start and at
            ``theta_final``.
        steps_done: optimiser updates applied (the last history step).
        stopped_early: whether early stopping ended the run.
        resumed_from: the step a checkpoint was resumed from (``None``: fresh start).
    """

    names: tuple
    bounds: tuple
    history: dict
    theta_initial: np.ndarray
    theta_final: np.ndarray
    theta_last: np.ndarray
    best_step: int
    train_loss_initial: float
    train_loss_final: float
    steps_done: int
    stopped_early: bool
    resumed_from: int | None


def _optimizer(optimizer, lr: float, clip: float | None):
    import optax  # here: the command line's parser reads this module's names (0.07 s)

    if isinstance(optimizer, str):
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)}; got {optimizer!r}")
        base = getattr(optax, optimizer)(lr)
    else:
        base = optimizer
    if clip is None or clip <= 0:
        return base
    return optax.chain(optax.clip_by_global_norm(clip), base)


def reverse_config(prob: G.Problem, bounds: Sequence[Bound]) -> SimConfig:
    """Bounded-loop configuration for reverse mode, sized once from the bounds."""
    lim = dict(zip(prob.names, bounds))
    base = jax.tree_util.tree_map(np.asarray, prob.base)
    return G.scan_config(base, prob.cfg,
                         k_min=lim["k"].lo if "k" in lim else None,
                         m_max=lim["m"].hi if "m" in lim else None,
                         dt_imp_max=lim["dt_imp"].hi if "dt_imp" in lim else None)


def fingerprint(prob: G.Problem, bounds: Sequence[Bound], *, lr: float, optimizer="adam",
                clip: float | None = 1.0, mode: str = "forward", meta: Mapping | None = None
                ) -> dict:
    """What a checkpoint must match to be resumed (JSON-able): the tuned names and their
    bounds, the optimiser settings, the gradient mode, and hashes of the problem's data
    (parameters, terrains, configuration, weights). ``meta`` adds caller's entries."""
    fp = {
        "names": list(prob.names),
        "bounds": [[b.lo, b.hi, b.scale] for b in bounds],
        "optimizer": optimizer if isinstance(optimizer, str) else repr(optimizer),
        "lr": float(lr),
        "clip": None if clip is None else float(clip),
        "mode": mode,
        "cfg": repr(tuple(prob.cfg)),
        "weights": [float(w) for w in prob.weights],
        "params_sha256": store.array_digest(prob.base),
        "terrain_sha256": store.array_digest(prob.terrain),
    }
    if prob.objective is not None:  # (absent for tracking: older checkpoints still match)
        fp["objective"] = repr(prob.objective)
    if meta:
        fp["meta"] = json.loads(json.dumps(dict(meta)))
    return fp


def load_checkpoint(path: str, fp: dict | None = None) -> dict | None:
    """The checkpoint at ``path`` (``None`` if there is none). Raises
    :class:`CheckpointMismatch` if it is unreadable or its fingerprint differs from ``fp``."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as fh:
            ck = json.load(fh)
        if ck.get("format") != CHECKPOINT_FORMAT or ck.get("version") != CHECKPOINT_VERSION:
            raise ValueError("not a slipjax tuning checkpoint")
    except (OSError, ValueError, AttributeError) as e:
        raise CheckpointMismatch(f"{path} cannot be resumed ({e}); use --overwrite to start "
                                 f"again") from None
    if fp is not None and ck.get("fingerprint") != fp:
        old = ck.get("fingerprint") or {}
        keys = sorted(k for k in set(old) | set(fp) if old.get(k) != fp.get(k))
        o_meta, n_meta = old.get("meta"), fp.get("meta")
        if "meta" in keys and isinstance(o_meta, dict) and isinstance(n_meta, dict):
            # the caller's description explains the data hashes and the names
            keys = [k for k in keys if k not in ("meta", "names", "params_sha256",
                                                 "terrain_sha256", "cfg")]
            keys += sorted(k for k in set(o_meta) | set(n_meta) if o_meta.get(k) != n_meta.get(k))
        raise CheckpointMismatch(f"{path} is from a different tuning (differs in: "
                                 f"{', '.join(keys)}); use --overwrite to start again")
    return ck


def _flatten_state(state) -> dict:
    leaves = jax.tree_util.tree_leaves(state)
    arrs = [np.asarray(x) for x in leaves]
    return {"leaves": [a.tolist() for a in arrs], "dtypes": [a.dtype.str for a in arrs],
            "shapes": [list(a.shape) for a in arrs]}


def _unflatten_state(template, flat: dict):
    treedef = jax.tree_util.tree_structure(template)
    leaves = [jnp.asarray(np.asarray(v, dtype=np.dtype(d)).reshape(s))
              for v, d, s in zip(flat["leaves"], flat["dtypes"], flat["shapes"])]
    if len(leaves) != treedef.num_leaves:
        raise CheckpointMismatch("checkpoint optimiser state does not fit the optimiser")
    return jax.tree_util.tree_unflatten(treedef, leaves)


def early_stop_step(losses: Sequence[float], patience: int, min_rel_improvement: float
                    ) -> int | None:
    """The first step at which early stopping triggers, or ``None``.

    A step improves if its loss is below ``best * (1 - min_rel_improvement)``, ``best``
    the loss of the last improving step (step 0 to begin with); stop at the step that is
    ``patience`` steps after the last improvement (``patience <= 0``: never).
    """
    if patience <= 0 or not losses:
        return None
    best, best_step = losses[0], 0
    for i in range(1, len(losses)):
        if losses[i] < best * (1.0 - min_rel_improvement):
            best, best_step = losses[i], i
        if i - best_step >= patience:
            return i
    return None


def _new_history(names):
    return {"step": [], "loss": [], "params": {n: [] for n in names},
            "grad": {n: [] for n in names}, "failed": [], "trip_limit": []}


def tune(prob: G.Problem, *, bounds: Mapping[str, Sequence] | Sequence[Bound] | None = None,
         steps: int = 50, lr: float = 0.1, optimizer="adam", clip: float | None = 1.0,
         mode: str = "forward", patience: int = 10, min_rel_improvement: float = 1e-4,
         checkpoint: str | None = None, overwrite: bool = False, progress: bool = True,
         meta: Mapping | None = None) -> TuneResult:
    """Minimise the objective of ``prob`` over ``prob.names``, starting at its values.

    Args:
        prob: the objective (:func:`slipjax.analyses.gradients.problem` or :func:`make_problem`).
        bounds: per-name overrides of :data:`DEFAULT_BOUNDS` (``(lo, hi[, scale])``), or a
            full sequence of :class:`Bound` in ``prob.names`` order.
        steps: optimiser updates to apply in total (including those of a resumed run).
        lr: learning rate, in ``z`` (see the module docstring).
        optimizer: ``"adam"`` (default), ``"adamw"``, ``"sgd"``, ``"rmsprop"`` (built with
            ``lr``), or an ``optax.GradientTransformation``.
        clip: ``optax.clip_by_global_norm`` of the ``z``-gradient (``None``: no clipping).
        mode: ``"forward"`` (jacfwd) or ``"reverse"`` (checkpointed bounded loops).
        patience: early stopping: steps without improvement before stopping (see
            :func:`early_stop_step`).
        min_rel_improvement: early stopping: the relative improvement that counts (see
            :func:`early_stop_step`).
        checkpoint: JSON file written atomically after every step, and resumed from.
        overwrite: start again even if ``checkpoint`` is from a different tuning.
        progress: show a tqdm progress bar (on stderr) with the loss.
        meta: extra JSON-able entries of the fingerprint (e.g. the command line).
    """
    names = tuple(prob.names)
    if bounds is None or isinstance(bounds, Mapping):
        bnds = resolve_bounds(names, bounds)
    else:
        bnds = tuple(check_bound(n, Bound(*b)) for n, b in zip(names, bounds))
        if len(bnds) != len(names):
            raise ValueError("give one bound per tuned parameter")
    if mode not in ("forward", "reverse"):
        raise ValueError(f"mode must be forward or reverse; got {mode!r}")
    if not (isinstance(steps, (int, np.integer)) and steps >= 0):
        raise ValueError(f"steps must be an integer >= 0; got {steps!r}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be > 0; got {lr!r}")
    theta0 = np.asarray(G.theta_of(prob), float)
    for n, b, v in zip(names, bnds, theta0):
        if not (b.lo < v < b.hi):
            raise ValueError(f"start {n}={v:g} is not strictly inside its bounds {b.lo:g}:{b.hi:g}")
    opt = _optimizer(optimizer, lr, clip)
    fp = fingerprint(prob, bnds, lr=lr, optimizer=optimizer, clip=clip, mode=mode, meta=meta)
    if mode == "reverse":
        prob = prob._replace(cfg=reverse_config(prob, bnds))

    z0 = to_z(bnds, theta0)
    opt_state = opt.init(jnp.asarray(z0))
    ck = None
    if checkpoint is not None:
        if overwrite and os.path.exists(checkpoint):
            os.unlink(checkpoint)
        ck = load_checkpoint(checkpoint, fp)
    if ck is not None and ck["step"] > steps:
        raise CheckpointMismatch(f"{checkpoint} is already at step {ck['step']}, beyond the "
                                 f"{steps} steps asked for; use --overwrite to start again")

    import optax

    @jax.jit
    def update(g, state, z):
        u, state = opt.update(g, state, z)
        return optax.apply_updates(z, u), state

    def evaluate_at(z, theta=None):
        theta = from_z(bnds, z) if theta is None else theta
        (val, (status, _)), grad = G.value_and_grad(prob, theta, mode=mode)
        val, grad, status = float(val), np.asarray(grad, float), np.asarray(status)
        if not (math.isfinite(val) and np.all(np.isfinite(grad))):
            raise FloatingPointError(f"non-finite objective or gradient at "
                                     f"{dict(zip(names, theta))}")
        return theta, val, grad, int(np.sum(status != OK)), G.trip_limited(status)

    def record(hist, step, theta, val, grad, failed, trips):
        hist["step"].append(step)
        hist["loss"].append(val)
        for i, n in enumerate(names):
            hist["params"][n].append(float(theta[i]))
            hist["grad"][n].append(float(grad[i]))
        hist["failed"].append(failed)
        hist["trip_limit"].append(trips)

    def save(step, z, state, hist):
        if checkpoint is not None:
            store.write_json(checkpoint, {
                "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "fingerprint": fp,
                "step": int(step), "z": [float(v) for v in np.asarray(z)],
                "opt_state": _flatten_state(state), "history": hist})

    if ck is not None:
        step, z = int(ck["step"]), np.asarray(ck["z"], float)
        opt_state = _unflatten_state(opt_state, ck["opt_state"])
        hist = ck["history"]
        resumed = step
    else:
        step, z, hist, resumed = 0, z0, _new_history(names), None
        theta, val, grad, failed, trips = evaluate_at(z, theta0)  # the exact start
        record(hist, 0, theta, val, grad, failed, trips)
        save(0, z, opt_state, hist)

    warned = []

    def warn_trips(s, trips):  # once per call; the history counts them at every step
        if trips and not warned:
            warned.append(s)
            print(f"slipjax: warning: step {s}: {trips} sample(s) hit the loop bound "
                  f"(status trip_limit) and count as failed", file=sys.stderr)

    warn_trips(step, hist["trip_limit"][-1])
    stop_at = early_stop_step(hist["loss"], patience, min_rel_improvement)
    bar = progress_bar(progress, steps, "tune", "it", step, file=sys.stderr, leave=False)

    def show():
        bar.set_postfix_str(f"loss={hist['loss'][-1]:.5g} " + " ".join(
            f"{n}={hist['params'][n][-1]:.5g}" for n in names))

    show()
    try:
        while step < steps and stop_at is None:
            g_p = np.array([hist["grad"][n][-1] for n in names], float)
            g_z = jnp.asarray(g_p * dp_dz(bnds, z))
            z_new, opt_state = update(g_z, opt_state, jnp.asarray(z))
            z = np.asarray(z_new, float)
            step += 1
            theta, val, grad, failed, trips = evaluate_at(z)
            record(hist, step, theta, val, grad, failed, trips)
            save(step, z, opt_state, hist)
            warn_trips(step, trips)
            stop_at = early_stop_step(hist["loss"], patience, min_rel_improvement)
            bar.update(1)
            show()
    finally:
        bar.close()

    losses = hist["loss"]
    best = int(np.argmin(losses))
    theta_of_row = lambda i: np.array([hist["params"][n][i] for n in names], float)  # noqa: E731
    return TuneResult(names, bnds, hist, theta_of_row(0), theta_of_row(best), theta_of_row(-1),
                      int(hist["step"][best]), float(losses[0]), float(losses[best]), step,
                      stop_at is not None and step < steps, resumed)


def history_rows(result_or_history) -> tuple[list[str], list[list]]:
    """CSV columns ``step, loss, <one per tuned parameter>`` and their rows."""
    h = result_or_history
    if isinstance(h, TuneResult):
        h = h.history
    names = list(h["params"])
    rows = [[h["step"][i], h["loss"][i]] + [h["params"][n][i] for n in names]
            for i in range(len(h["step"]))]
    return ["step", "loss"] + names, rows
