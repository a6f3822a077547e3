"""The Floquet figure: the spectral radius of the apex return map at its fixed point beside
the convergence region of the sweep (the dataset of ``sweeps/floquet.py``)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, TwoSlopeNorm

from .common import BAND_COLOR, save_figure

_SURVIVED_COLOR = "#f2c14e"  # survived, not converged
_FAILED_COLOR = "#d9d9d9"
_BAND_LINE_COLOR = "#5a2d82"  # the fixed point's error = tol


def floquet_map(ds, path: str, *, x: str = "mu", y: str = "k", title: str | None = None):
    """Spectral radius of the return map beside the sweep's convergence region (a PNG).

    ``ds``: the :class:`xarray.Dataset` of ``sweeps/floquet.py`` over two axes ``x`` and
    ``y`` with ``rho`` (spectral radius of ``DP`` at the fixed point, NaN where none),
    ``exists``, ``converged`` and ``survived`` (the sweep's). Left: ``rho`` (blue below 1,
    red above, on a scale centred at 1); right: converged / survived but not converged /
    failed. Both panels share their axes, draw the contour ``rho = 1`` and mark with ``x``
    the cells where no fixed point was found; dots on the right mark the cells where
    ``rho < 1`` and ``converged`` disagree, and, if ``ds`` has the fixed point's errors
    ``e_h_star`` and ``e_v_star``, a dashed contour where the larger of them is ``tol``
    (attribute ``tol``, default 0.01): a stable fixed point outside that band is never
    "converged" by the sweep's definition. Returns ``path``.
    """
    def grid(name, dtype):
        return np.asarray(ds[name].transpose(y, x), dtype)

    xs, ys = np.asarray(ds[x], float), np.asarray(ds[y], float)
    xe, ye = cell_edges(xs), cell_edges(ys)
    exists = grid("exists", bool)
    rho = np.ma.masked_where(~exists, np.nan_to_num(grid("rho", float), nan=1.0))
    conv = grid("converged", bool)
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 5.2), sharex=True, sharey=True)
    X, Y = np.meshgrid(xs, ys)
    a0, a1 = axes
    _rho_mesh(fig, a0, xe, ye, rho)
    cats = np.where(conv, 2, np.where(grid("survived", bool), 1, 0))
    cmap = ListedColormap([_FAILED_COLOR, _SURVIVED_COLOR, BAND_COLOR])
    a1.pcolormesh(xe, ye, cats, cmap=cmap, vmin=-0.5, vmax=2.5, shading="flat")
    contour = rho.count() and (rho < 1).any() and (rho > 1).any()
    for ax in axes:
        if contour:
            ax.contour(X, Y, rho, levels=[1.0], colors="k", linewidths=1.6)
        if (~exists).any():
            ax.plot(X[~exists], Y[~exists], "x", color="k", ms=5, mew=1.0)
        ax.set_xlabel(f"{x} [{ds[x].attrs.get('units', '')}]")
    a0.set_ylabel(f"{y} [{ds[y].attrs.get('units', '')}]")
    stable = exists & (np.asarray(ds["rho"].transpose(y, x).fillna(0.0)) < 1.0)
    wrong = stable != conv
    if wrong.any():
        a1.plot(X[wrong], Y[wrong], "o", color="k", ms=3)
    band = _tol_band(a1, ds, x, y, X, Y, exists)
    a0.set_title(r"Floquet: $\rho$ at the fixed point (x: none found)", fontsize=10)
    a1.set_title(f"sweep: converged (agreement with rho < 1: {100 * (1.0 - wrong.mean()):.1f} %)",
                 fontsize=10)
    a1.legend(handles=_legend_handles(band), fontsize=7.5, loc="upper left",
              bbox_to_anchor=(1.02, 1.0), frameon=False)
    if title is None:
        title = "Floquet multipliers of the apex return map vs. empirical convergence"
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def cell_edges(v):
    """Edges of cells centred on the values ``v`` (width 1 for a single value)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _rho_mesh(fig, ax, xe, ye, rho):
    """The spectral radius (masked: no fixed point) on a scale from 0 to at least 2 (at
    most 3) centred at 1, with its colourbar."""
    vmax = float(max(2.0, min(3.0, rho.max() if rho.count() else 2.0)))
    norm = TwoSlopeNorm(vmin=0.0, vcenter=1.0, vmax=vmax)
    mesh = ax.pcolormesh(xe, ye, rho, cmap="RdBu_r", norm=norm, shading="flat")
    cb = fig.colorbar(mesh, ax=ax, extend="max" if rho.count() and rho.max() > vmax else "neither")
    cb.set_label(r"spectral radius $\rho(DP(z^*))$")


def _tol_band(ax, ds, x, y, X, Y, exists) -> bool:
    """The dashed contour where the fixed point's ``max(|e_h*|, |e_v*|)`` is ``tol``, if
    ``ds`` has those errors and the contour exists; returns whether it was drawn."""
    if "e_h_star" not in ds or "e_v_star" not in ds:
        return False
    tol = float(ds.attrs.get("tol", 0.01))
    err = np.maximum(np.abs(ds["e_h_star"].transpose(y, x).values),
                     np.abs(ds["e_v_star"].transpose(y, x).values))
    err = np.ma.masked_where(~exists, np.nan_to_num(err, nan=0.0))
    band = bool(err.count() and (err < tol).any() and (err > tol).any())
    if band:
        ax.contour(X, Y, err, levels=[tol], colors=_BAND_LINE_COLOR, linewidths=1.4,
                   linestyles="--")
    return band


def _legend_handles(band: bool):
    """Legend entries of the right panel (with the tolerance contour if ``band``)."""
    handles = [plt.Line2D([], [], color="k", lw=1.6, label=r"$\rho = 1$")]
    if band:
        handles.append(plt.Line2D([], [], color=_BAND_LINE_COLOR, lw=1.4, ls="--",
                                  label=r"fixed point's $\max(|e_h^*|, |e_v^*|)$ = tol"))
    handles += [
        plt.Line2D([], [], ls="", marker="x", color="k", label="no fixed point found"),
        plt.Line2D([], [], ls="", marker="o", ms=3, color="k",
                   label=r"($\rho<1$) $\neq$ converged"),
        plt.Rectangle((0, 0), 1, 1, color=BAND_COLOR, label="converged"),
        plt.Rectangle((0, 0), 1, 1, color=_SURVIVED_COLOR, label="survived, not converged"),
        plt.Rectangle((0, 0), 1, 1, color=_FAILED_COLOR, label="failed")]
    return handles
