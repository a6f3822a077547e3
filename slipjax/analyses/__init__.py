"""The analyses, each built on the engine's one dispatch.

Sweeps and maps (:mod:`~slipjax.analyses.sweep` and its ``sweep_*`` parts), gradients
and tuning (:mod:`~slipjax.analyses.gradients`, :mod:`~slipjax.analyses.tune`), Floquet
multipliers and gait sensitivity (:mod:`~slipjax.analyses.stability`,
:mod:`~slipjax.analyses.sensitivity`), step tolerance
(:mod:`~slipjax.analyses.robustness`), viability (:mod:`~slipjax.analyses.viability`),
the MFPT on stochastic ground (:mod:`~slipjax.analyses.mfpt`,
:mod:`~slipjax.analyses.mesh`), the MFPT-optimal per-stride action
(:mod:`~slipjax.analyses.policy`) and survival tuning (:mod:`~slipjax.analyses.survival`).
Each is also reachable as ``slipjax.<name>`` (loaded on first use).
"""
