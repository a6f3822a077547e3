"""The model: one robot, written once (docs/model.md).

Parameters and their checks (:mod:`~slipjax.model.params`), records and status codes
(:mod:`~slipjax.model.records`), terrain and stochastic ground
(:mod:`~slipjax.model.terrain`, :mod:`~slipjax.model.ground`), the physics
(:mod:`~slipjax.model.dynamics`, :mod:`~slipjax.model.events`,
:mod:`~slipjax.model.flight`, :mod:`~slipjax.model.control`), the accuracy contract
(:mod:`~slipjax.model.accuracy`), the stance loop and the simulator
(:mod:`~slipjax.model.stance`, :mod:`~slipjax.model.integrate`) and the paper's named
experiments (:mod:`~slipjax.model.scenarios`). Nothing here batches, compiles or knows
about devices: that is :mod:`slipjax.engine`.
"""
