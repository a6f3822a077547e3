"""The MFPT figures: log10 of the mean first-passage time over one or two parameter axes
(the dataset of :func:`slipjax.analyses.mfpt.mfpt_dataset`), with the paper's point marked;
and the MFPT-optimal policy's action over its mesh (:func:`policy_figure`,
:func:`slipjax.analyses.policy.policy_dataset`)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..model.params import Params
from .common import save_figure
from .maps import AXIS_LABELS, MARK_STYLE, MISSING_COLOR
from .stability import cell_edges


def mfpt_figure(ds, path: str, *, x: str | None = None, y: str | None = None,
                title: str | None = None) -> str:
    """A heatmap of ``log10_mfpt`` over the axes ``x`` and ``y`` (default: the dataset's
    first two dimensions), grey where there is no flat-ground gait, the largest MFPT
    circled and the paper's point (Params.paper()) starred if it lies in the plane; over
    one axis, a curve. Configurations that never fail (MFPT inf) are left out (grey)
    and counted in the title. Returns ``path``."""
    dims = list(ds.log10_mfpt.dims)
    if not dims or len(dims) > 2:
        raise ValueError(f"mfpt_figure draws one or two axes; the dataset has {len(dims)}")
    x = x or dims[0]
    ok = np.asarray(ds.has_fixed_point, bool)
    lm = np.asarray(ds.log10_mfpt, float)
    paper = Params.paper()
    ttl = title or f"mean first-passage time on stochastic ground ({ds.attrs.get('ground', '')})"
    never = int(np.sum(ok & ~np.isfinite(lm)))
    if never and title is None:
        ttl += f"; {never} never fail (grey)"
    if len(dims) == 1:
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        xs = np.asarray(ds[x], float)
        fin = ok & np.isfinite(lm)
        ax.plot(xs[fin], lm[fin], "o-", color="#1f5fa8")
        ax.set_xlabel(AXIS_LABELS.get(x, x))
        ax.set_ylabel("log10 MFPT [strides]")
        if hasattr(paper, x):
            ax.axvline(float(getattr(paper, x)), color="k", ls="--", lw=1, label="paper")
            ax.legend()
    else:
        y = y or [d for d in dims if d != x][0]
        g = ds.log10_mfpt.transpose(y, x)
        okg = np.asarray(ds.has_fixed_point.transpose(y, x), bool)
        xs, ys = np.asarray(ds[x], float), np.asarray(ds[y], float)
        z = np.ma.masked_where(~okg | ~np.isfinite(np.asarray(g, float)), np.asarray(g, float))
        fig, ax = plt.subplots(figsize=(7.8, 5.6))
        ax.set_facecolor(MISSING_COLOR)
        im = ax.pcolormesh(cell_edges(xs), cell_edges(ys), z, cmap="viridis", shading="flat")
        fig.colorbar(im, ax=ax, label="log10 MFPT [strides]")
        if z.count():
            j, i = np.unravel_index(int(np.argmax(z.filled(-np.inf))), z.shape)
            ax.plot([xs[i]], [ys[j]], "o", ms=14, mfc="none", mec="red", mew=2,
                    label=f"largest: {10 ** float(z[j, i]):.3g} strides")
        px, py = getattr(paper, x, None), getattr(paper, y, None)
        if px is not None and py is not None and xs.min() <= px <= xs.max() and ys.min() <= py <= ys.max():
            ax.plot([float(px)], [float(py)], label="paper's point", **MARK_STYLE)
        ax.set_xlabel(AXIS_LABELS.get(x, x))
        ax.set_ylabel(AXIS_LABELS.get(y, y))
        ax.legend(loc="upper right", fontsize=8)
    ax.set_title(ttl, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def policy_figure(ds, path: str, *, title: str | None = None) -> str:
    """Which action the MFPT-optimal policy takes where: its mesh's nodes over (speed,
    apex height) and (speed, the controller's energy memory), coloured by the action
    (``ds``: :func:`slipjax.analyses.policy.policy_dataset`), the fixed point ``z*``
    starred; only the nodes the policy reaches. Returns ``path``."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    comp = [str(c) for c in ds.component.values]
    z = np.asarray(ds.state, float)
    reach = np.isfinite(np.asarray(ds.m, float))
    vals = np.asarray(ds.action_values, float)
    act = np.asarray(ds.action, int)
    name = ds.attrs.get("policy_parameter", "action")
    cmap = ListedColormap(plt.get_cmap("viridis")(np.linspace(0, 1, len(vals))))
    norm = BoundaryNorm(np.arange(len(vals) + 1) - 0.5, len(vals))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, (cx, cy) in zip(axes, (("vx", "h"), ("vx", "dE_plus"))):
        i, j = comp.index(cx), comp.index(cy)
        sc = ax.scatter(z[reach, i], z[reach, j], c=act[reach], cmap=cmap, norm=norm, s=7, lw=0)
        ax.plot([z[0, i]], [z[0, j]], label="z* of the fixed gain", **MARK_STYLE)
        ax.set_xlabel(f"{cx} at apex")
        ax.set_ylabel(f"{cy} at apex")
        ax.legend(loc="best", fontsize=8)
    cb = fig.colorbar(sc, ax=axes, ticks=np.arange(len(vals)))
    cb.ax.set_yticklabels([f"{v:.3g}" for v in vals])
    cb.set_label(f"{AXIS_LABELS.get(name, name)} chosen at the apex")
    mc = float(ds.mfpt_monte_carlo)
    ttl = title or (f"MFPT-optimal {name} ({ds.attrs.get('ground', '')}): {float(ds.mfpt):.4g} strides"
                    + (f" (Monte Carlo {mc:.4g})" if np.isfinite(mc) else "")
                    + f"; best constant {name} {float(ds.best_constant):.3g}: {float(ds.mfpt_best_constant):.4g};"
                    f" fixed gain {float(ds.mfpt_fixed):.4g}")
    fig.suptitle(ttl, fontsize=10)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
