"""slipjax: batched, differentiable SLIP runners under Hybrid Feedback Control, in JAX."""
