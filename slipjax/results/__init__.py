"""Results: what a run or a map means, and how it is written.

The metrics of docs/model.md#metrics as one streaming fold
(:mod:`~slipjax.results.metrics`), the JSON, CSV and table writers
(:mod:`~slipjax.results.report`) and small statistics over maps
(:mod:`~slipjax.results.stats`). Host- or JAX-side functions of records; nothing here
simulates.
"""
