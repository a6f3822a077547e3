"""Figures: of one run, of a sweep result, of the Floquet analysis and of a tuning.

The only package of slipjax that imports matplotlib (with the non-interactive Agg
backend, selected on import before pyplot is loaded). Its modules, by figure family:

- :mod:`slipjax.plot.runs`: figures of ONE run from its NumPy :class:`slipjax.Records`
  (``SimConfig(save_stance=K)``, ``K > 0``), its :class:`slipjax.Params` and terrain:
  :func:`trajectory` (the COM motion rebuilt from the records), :func:`paper_figure`
  and :func:`motion_sequence` (PNGs);
- :mod:`slipjax.plot.animation`: :func:`animate`, the run as a GIF or MP4;
- :mod:`slipjax.plot.maps`: :func:`stability_map`, the heatmaps of a sweep result (an
  :class:`xarray.Dataset` from :func:`slipjax.analyses.sweep.run_sweep`), its default axes
  :func:`pick_axes` and the outcome tables;
- :mod:`slipjax.plot.stability`: :func:`floquet_map`, the spectral radius of the
  return map beside the sweep's convergence region;
- :mod:`slipjax.plot.tuning`: :func:`tuning_figure`, loss and parameters per
  optimiser step;
- :mod:`slipjax.plot.viability`: :func:`viability_figure`, a transition map's viable
  state-action pairs, kernel bounds and measure (:mod:`slipjax.analyses.viability`);
- :mod:`slipjax.plot.mfpt`: :func:`mfpt_figure`, log10 of the mean first-passage time
  over a map of configurations (:mod:`slipjax.analyses.mfpt`), and :func:`policy_figure`,
  the MFPT-optimal policy's action over its mesh (:mod:`slipjax.analyses.policy`);
- :mod:`slipjax.plot.common`: the backend set-up, colours and the drawing helpers
  they share (ground, titles, legends, the zig-zag spring leg).

Everything is re-exported here: use ``slipjax.plot.<name>``.
"""

from .common import (BAND_COLOR, COM_COLOR, FAIL_COLOR, GROUND_COLOR,  # first: sets Agg
                      STANCE_COLOR)
from .animation import animate
from .maps import (AXIS_LABELS, MARK_STYLE, MISSING_COLOR, OUTCOME_COLORS, OUTCOME_LABELS,
                   OUTCOMES, pick_axes, stability_map)
from .runs import Trajectory, motion_sequence, paper_figure, trajectory
from .stability import floquet_map
from .mfpt import mfpt_figure, policy_figure
from .tuning import tuning_figure
from .viability import viability_figure


__all__ = [
    "AXIS_LABELS", "BAND_COLOR", "COM_COLOR", "FAIL_COLOR", "GROUND_COLOR", "MARK_STYLE",
    "MISSING_COLOR", "OUTCOMES", "OUTCOME_COLORS", "OUTCOME_LABELS", "STANCE_COLOR",
    "Trajectory", "animate", "floquet_map", "mfpt_figure", "policy_figure", "motion_sequence", "paper_figure", "pick_axes",
    "stability_map", "trajectory", "tuning_figure", "viability_figure",
]
