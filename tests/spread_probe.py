"""A module-level function of one sample for the device tests (edge.spread caches on it)."""


def double(x):
    return 2.0 * x
