"""Heatmaps of a sweep result (an :class:`xarray.Dataset` from
:func:`slipjax.analyses.sweep.run_sweep`): :func:`stability_map`, and :func:`pick_axes`, its
default axes.

The outcome tables (:data:`OUTCOMES`, :data:`OUTCOME_COLORS`, :data:`OUTCOME_LABELS`),
the axis labels (:data:`AXIS_LABELS`) and :data:`MISSING_COLOR` are shared with the
command line and the tests.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator

from ..results import report
from .common import inch_grid, save_figure
from ..model.params import CHOICES, Params
from ..model.records import STATUSES
from ..analyses.sweep import RESULT_VARIABLES, UNITS

#: Outcome categories of a sweep cell, in code order, with their colours: converged, survived
#: without converging, then each failure reason of docs/model.md#failure (and ``other`` for an unknown one).
OUTCOMES = ("converged", "survived") + tuple(STATUSES[1:]) + ("other",)
OUTCOME_LABELS = {"converged": "converged", "survived": "survived, not converged"}
OUTCOME_COLORS = {
    "converged": "#2ca02c", "survived": "#f5d547", "fall": "#d62728", "collapse": "#9467bd",
    "no_touchdown": "#8c564b", "no_apex": "#ff7f0e", "no_liftoff": "#e377c2",
    "bounce_back": "#1f77b4", "stubbed": "#7f7f7f", "non_finite": "#111111",
    "trip_limit": "#bcbd22", "step_too_coarse": "#aec7e8", "other": "#17becf",
}
MISSING_COLOR = "#d9d9d9"  # cells without a value (failed / never converged)
MARK_STYLE = dict(marker="*", ms=15, mfc="white", mec="black", mew=1.3, ls="none", zorder=6)

#: Axis labels of the swept quantities (SI units, as in the dataset).
AXIS_LABELS = {name: text.format(u=UNITS.get(name, "")) for name, text in {
    "m": "body mass m [{u}]", "k": "leg stiffness k [{u}]", "c": "leg damping c [{u}]",
    "r0": "leg rest length r0 [{u}]", "g": "gravity g [{u}]",
    "mu": "foot-placement gain mu [{u}] (Eq. 7)", "y_des": "desired apex height y_des [{u}]",
    "xd_des": "desired speed xd_des [{u}]", "x0": "initial x0 [{u}]",
    "y0": "initial apex height y0 [{u}]", "vx0": "initial speed vx0 [{u}]",
    "theta_td": "fixed touchdown angle theta_td [{u}]", "dt_imp": "RIC impulse duration [{u}]",
    "amplitude": "rough-ground amplitude A [{u}]", "step": "step height / pit depth [{u}]",
    "sigma": "stochastic ground: std of dh per stride sigma [{u}]",
    "a": "stochastic ground: dh uniform on [-a, a], a [{u}]",
    "seed": "terrain seed", "strategy": "compensation strategy", "controller": "controller",
    "ts_mode": "Ts model (Eq. 6)", "terrain": "terrain", "case": "case",
}.items()}
"""Axis labels of the swept quantities, with the units of :data:`slipjax.model.records.PARAM_UNITS`
and :data:`slipjax.model.terrain.SETTINGS` (:data:`slipjax.analyses.sweep.UNITS`)."""
_FACET_FIRST = ("terrain", "strategy", "controller", "ts_mode")
_PAPER_POINT = {k: v for k, v in Params._field_defaults.items()}
_NEEDED = RESULT_VARIABLES


# ------------------------------------------------------------------ axes and cells

def _is_categorical(values) -> bool:
    """Whether ``values`` are text (a categorical axis, such as ``strategy``)."""
    return np.asarray(values).dtype.kind in "USO"


def pick_axes(ds) -> tuple[str, str | None]:
    """Default heatmap axes of a sweep result: ``mu`` and ``k`` when both are dimensions,
    else its first two numeric dimensions other than ``seed`` (then any dimensions); the
    second is ``None`` for a one-dimensional sweep."""
    dims = list(ds["survived"].dims)
    if "mu" in dims and "k" in dims:
        return "mu", "k"
    numeric = [d for d in dims if d not in ("seed", "case") and d in ds.coords
               and not _is_categorical(ds[d].values)]
    order = numeric + [d for d in dims if d not in numeric and d != "seed"] + \
        [d for d in dims if d == "seed"]
    return order[0], (order[1] if len(order) > 1 else None)


def _auto_facet(ds, x, y):
    """The facet of :func:`stability_map` when none is given (see there)."""
    extra = [d for d in ds["survived"].dims if d not in (x, y)]
    cands = []
    for d in extra:
        cands.append(d)
        cands += [c for c, v in ds.coords.items() if v.dims == (d,) and c != d]
    for name in _FACET_FIRST:
        if name in cands:
            return name
    for name in cands:
        if name in ds.coords and _is_categorical(ds[name].values) and name not in (x, y):
            return name
    for d in extra:
        if d not in ("seed", "case"):
            return d
    return None


def _axis_geometry(values):
    """(edges, centres, tick labels or None, order) of one heatmap axis."""
    v = np.asarray(values)
    if _is_categorical(v):
        n = v.shape[0]
        return np.arange(n + 1) - 0.5, np.arange(n, dtype=float), [str(s) for s in v], np.arange(n)
    order = np.argsort(v, kind="stable")
    c = np.asarray(v[order], float)
    if c.size == 1:
        half = 0.5 * abs(c[0]) if c[0] != 0 else 0.5
        return np.array([c[0] - half, c[0] + half]), c, None, order
    mid = 0.5 * (c[1:] + c[:-1])
    edges = np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])
    return edges, c, None, order


def _axis_values(ds, name):
    """(values, label) of a heatmap axis: its coordinate, or for a dimension without one
    (the zipped ``case``) the values of the coordinates along it, as text."""
    if name in ds.coords and ds[name].dims == (name,):
        return ds[name].values, AXIS_LABELS.get(name, name)
    along = [c for c, v in ds.coords.items() if v.dims == (name,)]
    n = ds.sizes[name]
    if along:
        labels = [", ".join(str(ds[c].values[i]) for c in along) for i in range(n)]
        return np.asarray(labels), f"{name} ({', '.join(along)})"
    return np.asarray([str(i) for i in range(n)]), AXIS_LABELS.get(name, name)


def _base_value(ds, name):
    """The dataset's base value on axis ``name`` (attrs ``param_<name>``, or the terrain
    settings ``amplitude`` / ``step``), or None."""
    if f"param_{name}" in ds.attrs:
        v = ds.attrs[f"param_{name}"]
        if name in CHOICES:
            return CHOICES[name][int(v)]
        return float(v)
    if name in ("amplitude", "step") and name in ds.attrs:
        return float(ds.attrs[name])
    return None


def _fmt_value(name, v):
    """``"name = value unit"`` (the unit from :data:`AXIS_LABELS`)."""
    if isinstance(v, str):
        return f"{name} = {v}"
    unit = AXIS_LABELS.get(name, "").rsplit("[", 1)
    unit = unit[1].split("]")[0] if len(unit) == 2 else ""
    return f"{name} = {v:g}{' ' + unit if unit else ''}"


def _cell_stats(sub, x, y):
    """Per-cell statistics of one facet: arrays of shape (ny, nx) (sorted as the axes)."""
    rest = [d for d in sub["survived"].dims if d not in (x, y)]
    order = ([y] if y else []) + [x] + rest
    ny = sub.sizes[y] if y else 1
    nx = sub.sizes[x]

    def arr(name):
        a = sub[name].transpose(*order).values
        return a.reshape(ny, nx, -1)

    surv = arr("survived").astype(bool)
    conv = arr("converged").astype(bool) & surv
    reason = arr("fail_reason").astype(str)
    code = np.full(surv.shape, OUTCOMES.index("other"), np.int32)
    for j, name in enumerate(OUTCOMES[2:-1], start=2):
        code[reason == name] = j
    code[surv & ~conv] = 1
    code[conv] = 0
    counts = (code[..., None] == np.arange(len(OUTCOMES))).sum(axis=2)
    stc = arr("strides_to_converge").astype(float)
    stc = np.where(conv & (stc >= 0), stc, np.nan)
    eh, ev = arr("final_err_h").astype(float), arr("final_err_v").astype(float)
    err = np.where(surv, 100.0 * np.maximum(np.abs(eh), np.abs(ev)), np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells: NaN, no warning
        med_stc = np.nanmedian(stc, axis=2)
        med_err = np.nanmedian(err, axis=2)
    return dict(outcome=np.argmax(counts, axis=2), counts=counts, survived=surv.mean(axis=2),
                converged=conv.mean(axis=2), strides=med_stc, error=med_err,
                n_samples=surv.shape[2])


def _boundary(ax, ex, ey, frac, level=0.5, upsample=8):
    """Outline the cells with ``frac > level`` along the cell edges (a staircase)."""
    if not (np.nanmin(frac) < level < np.nanmax(frac)):
        return
    fine = np.kron(np.nan_to_num(frac, nan=0.0), np.ones((upsample, upsample)))

    def centres(e):
        out = []
        for a, b in zip(e[:-1], e[1:]):
            w = (b - a) / upsample
            out.append(a + w * (np.arange(upsample) + 0.5))
        return np.concatenate(out)

    fx, fy = centres(ex), centres(ey)
    # pad with an outside ring so that regions touching the border are closed at the edge
    fine = np.pad(fine, 1, constant_values=0.0)
    fx = np.concatenate([[ex[0]], fx, [ex[-1]]])
    fy = np.concatenate([[ey[0]], fy, [ey[-1]]])
    ax.contour(fx, fy, fine, levels=[level], colors="black", linewidths=1.2)


def _reorder(a, ox, oy):
    """``a`` (ny, nx) with its columns and rows sorted as the axes (``oy`` None: one row)."""
    a = a[:, ox] if a.ndim == 2 else a
    return a[oy] if oy is not None else a


# ------------------------------------------------------------------ the figure

class _Axis(NamedTuple):
    """One axis of the heatmaps: cell edges and centres, tick labels (categorical) or
    None, the order that sorts the dataset's values (None: the strip of a 1-D sweep) and
    the axis label."""

    edges: np.ndarray
    centres: np.ndarray
    ticks: list | None
    order: np.ndarray | None
    label: str


class _Mark(NamedTuple):
    """The dataset's base point on the heatmaps: its coordinates (None: not on that axis)
    and its legend label."""

    x: float | None
    y: float | None
    label: str


def stability_map(ds, x: str = "mu", y: str | None = "k", *, facet=None, path: str | None = None,
                  title: str | None = None, dpi: int = 120):
    """Heatmaps of a sweep result: outcome (with the failure reason), survival and
    convergence, strides to converge and final error, over axes ``x`` and ``y``.

    Args:
        ds: an :class:`xarray.Dataset` from :func:`slipjax.analyses.sweep.run_sweep` /
            :func:`slipjax.analyses.sweep.open_result` (needs ``survived``, ``converged``,
            ``fail_reason``, ``strides_to_converge``, ``final_err_h``, ``final_err_v``).
        x: the dimension on the horizontal axis (a numeric axis at its values, a
            categorical one such as ``strategy`` as labelled columns).
        y: the dimension on the vertical axis (likewise); ``y=None`` draws a
            one-dimensional sweep as a strip.
        facet: a further dimension, or a coordinate of one (``terrain`` of a zipped
            ``case`` dimension), drawn as one row of panels per value. ``None`` picks one:
            the first of ``terrain``, ``strategy``, ``controller``, ``ts_mode`` among the
            remaining dimensions and their coordinates, else another categorical
            coordinate, else the first remaining dimension other than ``seed`` and
            ``case``. ``False``: no facets.
        path: also save the figure there (PNG).
        title: replaces the generated title.

    Every other dimension (``seed``, the rest of a zipped ``case`` inside a facet, ...)
    is reduced per cell by this rule: survival and convergence become the fraction of
    the reduced samples (``P(survive)``, ``P(converge)`` columns, drawn only when some
    cell holds more than one sample), the outcome becomes the most frequent one (ties go
    to the earlier of :data:`OUTCOMES`), strides to converge the median over the samples
    that converged, and the final error the median over the samples that survived.

    Panels: (1) outcome: converged, survived without converging, or the failure reason
    (one legend entry per reason present, with its count of configurations); (2, 3)
    survival and convergence fractions when reduced; (4) strides to converge (docs/model.md#metrics);
    (5) final error ``max(|e_h|, |e_v|)`` of the last apex [%], logarithmic, with the
    tolerance marked on its colourbar. Grey cells have no value (failed, or never
    converged). Colour scales are shared by all facets. The dataset's base point
    (attributes ``param_<name>``; for the paper preset mu = 0.1 s and k = 6000 N/m) is
    marked with a white star on every panel when both axes have one (a dashed line when
    only one has), and the boundary of the converged region (``P(converge) = 0.5``) is
    drawn on the quantitative panels. Every heatmap axes is labelled
    ``"stability_map:<panel>:<facet value>"`` (see ``Axes.get_label``).

    Returns the :class:`matplotlib.figure.Figure` (not registered with pyplot).
    """
    _check_axes(ds, x, y)
    facet, rows = _facet_rows(ds, x, y, facet)
    stats = [(v, _cell_stats(sub, x, y)) for v, sub in rows]
    reduced = max(s["n_samples"] for _, s in stats) > 1
    panels = ["outcome"] + (["survived", "converged"] if reduced else []) + ["strides", "error"]
    xa, ya = _heatmap_axis(ds, x), _heatmap_axis(ds, y)
    tol = 100.0 * float(ds.attrs.get("tol", report.TOL))  # [%]
    spec = _panel_spec(stats, reduced, tol)
    mark = _base_mark(ds, x, y, xa, ya)
    contour = (xa.ticks is None and ya.ticks is None and xa.centres.size > 1
               and ya.centres.size > 1)
    if title is None:
        title = _map_title(ds, x, y, facet, rows, stats, tol)
    fig = Figure(dpi=dpi)
    axes = fig.subplots(len(stats), len(panels), squeeze=False, sharex=True, sharey=True)
    images = {}
    for r, (fv, s) in enumerate(stats):
        for c, name in enumerate(panels):
            ax = axes[r, c]
            images[name] = _heatmap(ax, s, name, spec[name], xa, ya, mark, contour)
            ax.set_label(f"stability_map:{name}:" + ("" if fv is None else f"{facet}={fv}"))
            if r == 0:
                ax.set_title(spec[name][0], fontsize=10, loc="left")
            if r == len(stats) - 1:
                ax.set_xlabel(xa.label)
            if c == 0:
                ax.set_ylabel(_row_label(ya.label, facet, fv))
    _ticks(axes, xa, ya)
    handles = _legend_handles(stats, axes[0, 0], mark, contour)
    margins = _layout(fig, axes, y is not None, handles, title)
    _colorbars(fig, axes, panels, images, spec, tol)
    fig.legend(handles=handles, loc="upper left", fontsize=8.5, frameon=False,
               title="outcome (configurations)", title_fontsize=9, alignment="left",
               bbox_to_anchor=(1.0 - (margins["right"] - 0.15) / fig.get_figwidth(),
                               1.0 - (margins["top"] - 0.1) / fig.get_figheight()))
    fig.suptitle(title, fontsize=11, x=0.5 * (1.0 - margins["right"] / fig.get_figwidth()),
                 y=1.0 - 0.08 / fig.get_figheight(), va="top")
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig


def _check_axes(ds, x, y):
    """Raise ValueError unless ``ds`` is a sweep result with distinct dimensions ``x``
    and ``y`` (``y`` may be None)."""
    missing = [v for v in _NEEDED if v not in ds.variables]
    if missing:
        raise ValueError(f"not a slipjax sweep result: no variable {missing[0]!r}")
    dims = list(ds["survived"].dims)
    for name, what in ((x, "x"), (y, "y")):
        if name is not None and name not in dims:
            raise ValueError(f"{what} axis {name!r} is not a dimension of the result "
                             f"(dimensions: {', '.join(dims)})")
    if x == y:
        raise ValueError(f"x and y are the same dimension {x!r}")


def _facet_rows(ds, x, y, facet):
    """The facet (``None`` picks one, ``False`` none: see :func:`stability_map`) and the
    rows of panels: ``(facet value or None, sub-dataset)`` per row."""
    if facet is None:
        facet = _auto_facet(ds, x, y)
    elif facet is False:
        facet = None
    if facet is None:
        return None, [(None, ds)]
    dims = list(ds["survived"].dims)
    if facet in (x, y):
        raise ValueError(f"facet {facet!r} is already the x or y axis")
    if facet not in ds.coords and facet not in dims:
        raise ValueError(f"facet {facet!r} is not a dimension or coordinate of the result "
                         f"(dimensions: {', '.join(dims)})")
    fdim = facet if facet in dims else ds[facet].dims[0]
    if fdim in (x, y) or ds[facet].ndim != 1:
        raise ValueError(f"facet {facet!r} must vary along a dimension other than x and y")
    fvals = ds[facet].values
    if facet in dims:
        rows = [(str(v) if _is_categorical(fvals) else v, ds.isel({fdim: [i]}))
                for i, v in enumerate(fvals)]
    else:
        uniq = list(dict.fromkeys(fvals.tolist()))
        rows = [(u, ds.isel({fdim: np.nonzero(fvals == u)[0]})) for u in uniq]
    return facet, rows


def _heatmap_axis(ds, name) -> _Axis:
    """The :class:`_Axis` of dimension ``name`` (``None``: the strip of a 1-D sweep)."""
    if name is None:
        return _Axis(np.array([-0.5, 0.5]), np.array([0.0]), None, None, "")
    values, label = _axis_values(ds, name)
    return _Axis(*_axis_geometry(values), label)


def _panel_spec(stats, reduced, tol):
    """Per panel: (column title, colour map, norm, colourbar label); the colour scales of
    strides and errors cover all facets, the error scale spans the tolerance ``tol`` [%]."""
    cmap_out = ListedColormap([OUTCOME_COLORS[o] for o in OUTCOMES])
    norm_out = BoundaryNorm(np.arange(len(OUTCOMES) + 1) - 0.5, len(OUTCOMES))
    all_stc = np.concatenate([s["strides"].ravel() for _, s in stats])
    stc_hi = np.nanmax(all_stc) if np.any(np.isfinite(all_stc)) else 2.0
    norm_stc = Normalize(vmin=min(1.0, stc_hi - 1), vmax=max(stc_hi, 2.0))
    all_err = np.concatenate([s["error"].ravel() for _, s in stats])
    pos = all_err[np.isfinite(all_err) & (all_err > 0)]
    e_lo = max(float(pos.min()), 1e-4) if pos.size else tol / 10
    e_hi = float(pos.max()) if pos.size else tol * 10
    norm_err = LogNorm(vmin=min(e_lo, tol / 3), vmax=max(e_hi, tol * 3))
    med = " (median)" if reduced else ""
    return {
        "outcome": ("outcome" + (" (most frequent)" if reduced else ""), cmap_out, norm_out, None),
        "survived": ("P(survive)", plt.get_cmap("RdYlGn"), Normalize(0, 1),
                     "P(survive): fraction survived"),
        "converged": ("P(converge)", plt.get_cmap("RdYlGn"), Normalize(0, 1),
                      "P(converge): fraction converged"),
        "strides": ("strides to converge" + med, plt.get_cmap("viridis"), norm_stc,
                    "strides to converge" + med + "; grey: not converged"),
        "error": ("final error" + med, plt.get_cmap("plasma"), norm_err,
                  "final error max(|e_h|, |e_v|) of the last apex [%]; grey: failed"),
    }


def _mark_coord(v, axis: _Axis):
    """Where the base value ``v`` sits on ``axis`` (None: no value, or off the axis)."""
    if v is None:
        return None
    if axis.ticks is not None:
        return float(axis.ticks.index(v)) if isinstance(v, str) and v in axis.ticks else None
    if isinstance(v, str) or not (axis.edges[0] <= v <= axis.edges[-1]):
        return None
    return float(v)


def _base_mark(ds, x, y, xa, ya) -> _Mark:
    """The mark of the dataset's base point (the paper operating point when it is one)."""
    bx, by = _base_value(ds, x), (_base_value(ds, y) if y is not None else None)
    is_paper = all(v is None or isinstance(v, str) or
                   (n in _PAPER_POINT and np.isclose(v, _PAPER_POINT[n]))
                   for n, v in ((x, bx), (y, by)))
    parts = [_fmt_value(n, v) for n, v in ((x, bx), (y, by)) if v is not None]
    label = ("paper operating point" if is_paper else "base point") + (
        f": {', '.join(parts)}" if parts else "")
    return _Mark(_mark_coord(bx, xa), _mark_coord(by, ya), label)


def _heatmap(ax, s, name, spec, xa, ya, mark, contour):
    """Draw panel ``name`` of the cell statistics ``s`` of one facet on ``ax``: the cells
    (grey: no value), the converged-region boundary (if ``contour``, not on the outcome
    panel) and the base-point mark; returns the mesh."""
    _, cmap, norm, _ = spec
    data = _reorder(np.asarray(s[name], float), xa.order, ya.order)
    image = ax.pcolormesh(xa.edges, ya.edges, np.ma.masked_invalid(data),
                          cmap=cmap.with_extremes(bad=MISSING_COLOR), norm=norm, shading="flat",
                          rasterized=True)
    ax.set_facecolor(MISSING_COLOR)
    if contour and name != "outcome":
        frac = _reorder(np.asarray(s["converged"], float), xa.order, ya.order)
        _boundary(ax, xa.edges, ya.edges, frac)
    if mark.x is not None and mark.y is not None:
        ax.plot([mark.x], [mark.y], label=mark.label, **MARK_STYLE)
    elif mark.x is not None:
        ax.axvline(mark.x, color="white", ls="--", lw=1.5, label=mark.label)
    elif mark.y is not None:
        ax.axhline(mark.y, color="white", ls="--", lw=1.5, label=mark.label)
    ax.tick_params(labelsize=8)
    ax.set_xlim(xa.edges[0], xa.edges[-1])
    ax.set_ylim(ya.edges[0], ya.edges[-1])
    return image


def _row_label(label, facet, fv):
    """The y label of a row of panels: the axis label, under the facet value if any."""
    if fv is None:
        return label
    return f"{_fmt_value(facet, fv)}\n{label}" if label else _fmt_value(facet, fv)


def _ticks(axes, xa, ya):
    """Few values: label them all; many: the usual ticks; categorical: their names."""
    for ax in axes.ravel():
        if xa.ticks is not None:
            ax.set_xticks(xa.centres, xa.ticks)
        elif xa.centres.size <= 10:
            ax.set_xticks(xa.centres, [f"{v:g}" for v in xa.centres])
        if ya.order is None:  # the strip of a 1-D sweep
            ax.set_yticks([])
        elif ya.ticks is not None:
            ax.set_yticks(ya.centres, ya.ticks)
        elif ya.centres.size <= 10:
            ax.set_yticks(ya.centres, [f"{v:g}" for v in ya.centres])


PANEL_INCHES = (3.5, 2.9, 1.3)
"""A heatmap panel's width, and its height for a 2-D map and a 1-D one [in]."""


def _chars(text: str) -> int:
    """The longest line of ``text``, in characters."""
    return max((len(line) for line in str(text).split("\n")), default=0)


def _layout(fig, axes, two_d: bool, handles, title) -> dict:
    """Size ``fig`` and place its ``axes`` (rows x panels) with margins in inches worked out
    from what they hold (:func:`slipjax.plot.common.inch_grid`; no layout engine): the y
    label's lines and tick labels on the left, the legend's longest entry on the right,
    the title's lines on top, the x label and the colourbars below. Returns the margins
    [in] (``left``, ``right``, ``top``, ``bottom``)."""
    n_rows, n_cols = axes.shape
    y_label = max((a.get_ylabel() for a in axes[:, 0]), key=lambda t: t.count("\n"))
    y_ticks = max((_chars(t.get_text()) for t in axes[0, 0].get_yticklabels()), default=6)
    labels = [h.get_label() for h in handles] + ["outcome (configurations)"]
    m = dict(left=0.3 + 0.2 * (y_label.count("\n") + 1) + 0.085 * max(y_ticks, 5),
             right=0.75 + 0.065 * max(_chars(t) for t in labels),
             top=0.4 + 0.2 * (title.count("\n") + 1), bottom=1.35)
    gap = 0.3
    w, h = PANEL_INCHES[0], PANEL_INCHES[1 if two_d else 2]
    size = (n_cols * w + (n_cols - 1) * gap + m["left"] + m["right"],
            n_rows * h + (n_rows - 1) * gap + m["top"] + m["bottom"])
    fig.set_size_inches(size)
    axes[0, 0].get_subplotspec().get_gridspec().update(**inch_grid(size, n_rows, n_cols, hgap=gap, wgap=gap, **m))
    for ax in axes.ravel():  # (GridSpec.update moves the axes of pyplot's figures only)
        ax.set_subplotspec(ax.get_subplotspec())
    return m


def _colorbars(fig, axes, panels, images, spec, tol):
    """One colourbar under each quantitative column, shared by its facets (integer ticks
    for strides; for the error, ticks at 1 and 3 per decade and the tolerance ``tol``),
    in the bottom margin :func:`_layout` leaves (0.45-0.59 in above the figure's edge)."""
    height = fig.get_figheight()
    for c, name in enumerate(panels):
        if name == "outcome":
            continue
        box = axes[-1, c].get_position()
        cax = fig.add_axes((box.x0 + 0.05 * box.width, 0.45 / height, 0.9 * box.width, 0.14 / height),
                           label="<colorbar>")
        cb = fig.colorbar(images[name], cax=cax, orientation="horizontal")
        cb.set_label(spec[name][3], fontsize=8.5)
        cb.ax.tick_params(labelsize=8)
        if name == "strides":
            cb.ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if name == "error":
            cb.ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 3.0)))
            cb.ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            cb.ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
            cb.ax.axvline(tol, color="black", lw=2)
            cb.ax.text(tol, 1.05, f"tol {tol:g} %", transform=cb.ax.get_xaxis_transform(),
                       ha="center", va="bottom", fontsize=8)


def _legend_handles(stats, ax0, mark, contour):
    """Legend entries: each outcome present (converged and survived always) with its count
    of configurations, the base-point mark (from ``ax0``), the boundary, the grey cells."""
    total = sum(s["counts"].sum(axis=(0, 1)) for _, s in stats)
    present = [i for i, o in enumerate(OUTCOMES) if total[i] > 0 or o in ("converged", "survived")]
    handles = [Patch(facecolor=OUTCOME_COLORS[OUTCOMES[i]], edgecolor="black", lw=0.5,
                     label=f"{OUTCOME_LABELS.get(OUTCOMES[i], 'failed: ' + OUTCOMES[i])} "
                           f"({int(total[i])})") for i in present]
    if mark.x is not None or mark.y is not None:
        handles.append(ax0.get_legend_handles_labels()[0][0])
    if contour:
        handles.append(plt.Line2D([], [], color="black", lw=1.1,
                                  label="converged-region boundary"))
    handles.append(Patch(facecolor=MISSING_COLOR, edgecolor="black", lw=0.5,
                         label="grey: no value"))
    return handles


def _map_title(ds, x, y, facet, rows, stats, tol):
    """The generated title: what was swept, what was held fixed, what "converged" means
    and, when cells hold several samples, what they were reduced over."""
    attrs = ds.attrs
    dims = list(ds["survived"].dims)
    fixed = []
    if "strategy" not in ds.coords and "param_strategy" in attrs:
        fixed.append(f"strategy {CHOICES['strategy'][int(attrs['param_strategy'])].upper()}")
    if "controller" not in ds.coords and "param_controller" in attrs:
        fixed.append(f"controller {CHOICES['controller'][int(attrs['param_controller'])]}")
    if "terrain" not in ds.coords and "terrain" in attrs:
        fixed.append(f"terrain {attrs['terrain']}")
    n_cfg = int(np.prod([ds.sizes[d] for d in dims]))
    line1 = (f"Stability map over {x}" + (f" and {y}" if y else "") +
             f": {n_cfg} configurations, {int(attrs.get('n_strides', 0))} strides"
             + (", " + ", ".join(fixed) if fixed else ""))
    line2 = (f"converged = survived and the last {int(attrs.get('tol_last', report.K_LAST))} "
             f"apexes within {tol:g} % in height and speed")
    if max(s["n_samples"] for _, s in stats) > 1:
        nsamp = " or ".join(sorted({str(s["n_samples"]) for _, s in stats}, key=int))
        line2 += (f"\neach cell: {nsamp} samples over "
                  f"{', '.join(_reduced_over(ds, x, y, facet, rows))} (fractions, "
                  "most frequent outcome, medians)")
    return line1 + "\n" + line2


def _reduced_over(ds, x, y, facet, rows):
    """Names of what each cell is reduced over: the dimensions other than the axes and
    the facet, a zipped dimension named by its coordinates that vary inside a facet."""
    dims = list(ds["survived"].dims)
    over = [d for d in dims if d not in (x, y) and d != (facet if facet in dims else None)]
    if facet is None or facet in dims:
        return over
    fdim = ds[facet].dims[0]
    varying = [c for c, v in ds.coords.items() if v.dims == (fdim,) and c not in (facet, fdim)
               and any(len(set(sub[c].values.tolist())) > 1 for _, sub in rows)]
    return [d if d != fdim else (", ".join(varying) or f"{d} within {facet}") for d in over]
