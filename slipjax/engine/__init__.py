"""The engine: one-robot functions made into compiled batch calls, and the files they fill.

The one dispatch, lane rule, packing and cast (:mod:`~slipjax.engine.edge`), ``run``
and the one simulation program (:mod:`~slipjax.engine.runner`), long runs in blocks of
strides (:mod:`~slipjax.engine.blocks`), devices and XLA options
(:mod:`~slipjax.engine.devices`), the compilation cache (:mod:`~slipjax.engine.cache`),
atomic files, fingerprints and resumable parts (:mod:`~slipjax.engine.store`) and the
progress bar (:mod:`~slipjax.engine.progress`).
"""
