"""The one progress bar of slipjax's long jobs (sweeps, step tolerance, tuning, MFPT).

:func:`bar` is a ``tqdm`` bar on stderr (``tqdm.auto``: a widget in a notebook), or, when
it is not to be shown, :class:`NoBar`, which takes the same calls and draws nothing (so
that a job that runs without a bar does not import tqdm).
"""

from __future__ import annotations


class NoBar:
    """A progress bar that draws nothing (what :func:`bar` gives with ``show=False``)."""

    def update(self, n=1):
        """Nothing (a bar advances ``n`` steps)."""

    def set_postfix_str(self, s=""):
        """Nothing (a bar shows ``s`` after its count)."""

    def close(self):
        """Nothing (a bar is closed)."""


def bar(show: bool, total: int, desc: str, unit: str = "it", initial: int = 0, **options):
    """A progress bar of ``total`` steps (``initial`` of them done, as when a job
    resumes), labelled ``desc`` and counted in ``unit``; ``options``: further ``tqdm``
    keywords (``smoothing``, ``leave``, ``file``...). ``show=False``: a :class:`NoBar`."""
    if not show:
        return NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit=unit, desc=desc, dynamic_ncols=True, **options)
