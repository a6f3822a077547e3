"""The tuning figure: loss and tuned parameters against optimiser step."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from .common import COM_COLOR, FAIL_COLOR, STANCE_COLOR, save_figure


def tuning_figure(history, path: str, *, title: str | None = None, dpi: int = 120) -> str:
    """Loss and tuned parameters against optimiser step (a :func:`slipjax.analyses.tune.tune` history).

    ``history`` is a dict with lists ``step`` and ``loss`` (the training objective) and
    ``params``, a dict name -> values per step (as :attr:`slipjax.analyses.tune.TuneResult.history`
    or the ``history`` of ``checkpoint.json``). Top panel: the loss on a log axis with the
    lowest point marked; below it one panel per parameter. Writes a PNG to ``path``.
    """
    step = np.asarray(history["step"], float)
    loss = np.asarray(history["loss"], float)
    params = dict(history["params"])
    n = len(params)
    fig, axes = plt.subplots(1 + n, 1, figsize=(7.5, 2.6 + 1.9 * n), sharex=True, squeeze=False,
                             constrained_layout=True)
    axes = axes[:, 0]
    best = int(np.argmin(loss)) if loss.size else 0
    _loss_panel(axes[0], step, loss, best)
    for ax, (name, values) in zip(axes[1:], params.items()):
        v = np.asarray(values, float)
        ax.plot(step, v, "-o", color=STANCE_COLOR, ms=3, lw=1.4)
        if v.size:
            ax.axhline(v[best], color=FAIL_COLOR, lw=0.8, ls="--")
            ax.annotate(f"{v[0]:.4g} -> {v[best]:.4g}", xy=(0.01, 0.93), xycoords="axes fraction",
                        va="top", fontsize=8.5)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("optimiser step")
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(title or f"Tuning {', '.join(params)}: training objective and parameters",
                 fontsize=11)
    save_figure(fig, path, dpi=dpi)
    plt.close(fig)
    return path


def _loss_panel(ax, step, loss, best):
    """The loss per step, with its lowest point (step index ``best``) marked; logarithmic
    when all values are positive."""
    ax.plot(step, loss, "-o", color=COM_COLOR, ms=3, lw=1.4, label="training objective")
    if loss.size:
        ax.plot(step[best], loss[best], "*", color=FAIL_COLOR, ms=12,
                label=f"lowest: {loss[best]:.4g} at step {int(step[best])}")
    if loss.size and np.all(loss > 0):
        ax.set_yscale("log")
    ax.set_ylabel("loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8.5, frameon=False)
