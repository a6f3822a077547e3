"""Opt-in persistent compilation cache for the command line and the study scripts.

A fresh ``slipjax`` process spends most of a small sweep compiling (about 4-8 s on a
2-core CPU). With the cache on, XLA's compiled programs are kept on disk and a later
process with the same shapes and settings loads them instead. The library itself never
turns it on (that is the application's choice); the CLI and ``sweeps/`` scripts do.

Directory: ``$SLIPJAX_CACHE_DIR`` or ``~/.cache/slipjax/xla``; ``SLIPJAX_CACHE=0`` turns
it off.
"""

from __future__ import annotations

import os


def enable() -> str | None:
    """Turn on JAX's persistent compilation cache; return its directory (None if off).

    Call before the first compilation. Harmless if the directory cannot be made.
    """
    if os.environ.get("SLIPJAX_CACHE", "1") == "0":
        return None
    import jax

    path = os.environ.get("SLIPJAX_CACHE_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "slipjax", "xla")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path
