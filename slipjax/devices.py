"""One JAX device per CPU core, for the command line and the study scripts.

JAX shows a CPU as a single device, which runs a compiled program on one core. A sweep
chunk is ``shard_map``-ped over the local devices (:func:`slipjax.sweep.chunk_function`),
each device running its shard's loops on its own, so exposing each core as a device
splits a chunk across cores: measured 700 -> 343 ms for a 4096-configuration chunk on 2
cores. The library never changes this itself (it is the application's choice, and it
must happen before JAX starts); the CLI and the ``sweeps/`` scripts do.

``SLIPJAX_DEVICES=N`` sets the number (``1``: leave JAX's default); an
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` already set wins.
"""

from __future__ import annotations

import os


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def use_all_cores() -> int | None:
    """Ask JAX for one CPU device per core; return the number asked for (None if left alone).

    Call before JAX's first computation; later it is too late and nothing changes.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    want = os.environ.get("SLIPJAX_DEVICES")
    n = int(want) if want and want.isdigit() else cores()
    if n <= 1:
        return None
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", n)
    except Exception:  # the backend is already up, or this jax lacks the option
        return None
    return n
