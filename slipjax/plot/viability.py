"""The viability figure: the state-action plane coloured failing / non-viable / viable, the
kernel's bounds, and the measure beside it (as Heim & Sproewitz, IEEE T-RO 2019, draw it)."""

from __future__ import annotations

import numpy as np

from .common import inch_grid, save_figure  # (first: the Agg backend)
from .maps import AXIS_LABELS

STATE_LABELS = {"s": "normalised apex height s", "y0": "apex height y [m]", "vx0": "apex speed vx [m/s]"}
FAILING, NON_VIABLE = "#3b3b3b", "#d9d9d9"


def _axis(ds, name):
    v = ds[name].values
    if name == "theta_td":
        return np.degrees(v), "touchdown angle theta_td [deg from the vertical]"
    return v, AXIS_LABELS.get(name, name)


def viability_figure(ds, path: str | None = None):
    """Draw a kernel Dataset (:func:`slipjax.analyses.viability.kernel`); save to ``path`` if given.

    One state and one action: the state-action plane (failing dark grey, non-viable light
    grey, viable pairs coloured by the measure ``Q_M`` of where they land), the kernel's
    bounds as dashed lines, and ``S_M`` against the state beside it. Other shapes: the
    first state against the first action (other axes reduced by any/mean), or for a
    closed loop the next state against the state. Returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    sdims = ds.attrs["state_dims"].split()
    adims = ds.attrs.get("action_dims", "").split()
    s_name = sdims[0]
    s_vals = ds[s_name].values
    s_label = STATE_LABELS.get(s_name, s_name)
    size = (11, 4.6)
    fig, (ax, axm) = plt.subplots(1, 2, figsize=size, sharey=True, gridspec_kw=dict(
        width_ratios=[3, 1], **inch_grid(size, 1, 2, left=0.65, right=0.2, bottom=0.75, top=0.55, wgap=0.45)))
    sv = ds.S_V.values
    if sv.ndim > 1:
        sv = sv.reshape(sv.shape[0], -1).any(axis=1)
    if adims:
        a_name = adims[0]
        a_vals, a_label = _axis(ds, a_name)
        order = [s_name, a_name] + [d for d in sdims + adims if d not in (s_name, a_name)]
        qf = ds.Q_F.transpose(*order).values
        qv = ds.Q_V.transpose(*order).values
        qm = ds.Q_M.transpose(*order).values
        if qf.ndim > 2:
            extra = tuple(range(2, qf.ndim))
            qf, qv, qm = qf.all(axis=extra), qv.any(axis=extra), qm.mean(axis=extra)
        ax.pcolormesh(a_vals, s_vals, np.where(qf, 0.0, 1.0), shading="nearest",
                      cmap=ListedColormap([FAILING, NON_VIABLE]), vmin=0, vmax=1)
        im = ax.pcolormesh(a_vals, s_vals, np.ma.masked_where(~qv, qm), shading="nearest",
                           cmap="viridis", vmin=0, vmax=max(float(qm.max()), 1e-9))
        fig.colorbar(im, ax=ax, label="measure of the landing state Q_M", pad=0.01)
        ax.set_xlabel(a_label)
        ax.plot([], [], "s", color=FAILING, label="fails")
        ax.plot([], [], "s", color=NON_VIABLE, label="does not fail, not viable")
        ax.set_title("transition map: viable state-action pairs coloured by their measure", fontsize=10)
    else:
        nxt = ds[f"{s_name}_next"].values.reshape(len(s_vals), -1)[:, 0]
        ok = ~ds.Q_F.values.reshape(len(s_vals), -1)[:, 0]
        ax.plot(nxt[ok], s_vals[ok], ".", color="#888888", label="next state")
        ax.plot(nxt[ok & sv], s_vals[ok & sv], ".", color="#2ca02c", label="viable")
        ax.plot(s_vals, s_vals, "k:", lw=0.8, label="fixed points")
        ax.set_xlabel(f"{s_label} at the next apex")
        ax.set_title("closed-loop transition map", fontsize=10)
    if sv.any():
        lo, hi = s_vals[sv].min(), s_vals[sv].max()
        for v in (lo, hi):
            ax.axhline(v, color="white", ls="--", lw=1.0)
            axm.axhline(v, color="black", ls="--", lw=0.8)
        ax.plot([], [], "--", color="black", lw=0.8, label=f"kernel bounds {lo:.3g}-{hi:.3g}")
    ax.set_ylabel(s_label)
    ax.legend(fontsize=8, loc="upper left", framealpha=0.85)
    sm = ds.S_M.values
    if sm.ndim > 1:
        sm = sm.reshape(sm.shape[0], -1).mean(axis=1)
    axm.fill_betweenx(s_vals, 0, sm, color="#1f77b4", alpha=0.5, step="mid")
    axm.plot(sm, s_vals, color="#1f77b4", drawstyle="steps-mid")
    axm.set_xlabel("measure S_M\n(fraction of viable actions)")
    axm.set_xlim(0, max(1e-9, float(sm.max())) * 1.1)
    title = "viability kernel and measure (vibly's conventions, docs/model.md#viability)"
    if "energy" in ds.attrs:
        title += f"; energy level {float(ds.attrs['energy']):.0f} J"
    fig.suptitle(title, fontsize=11)
    if path is not None:
        save_figure(fig, path, dpi=120)
        plt.close(fig)
    return fig
