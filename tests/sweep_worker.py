"""Run a small sweep as one process of a ``jax.distributed`` group (used by test_sweep.py).

Usage: python sweep_worker.py COORDINATOR NUM_PROCESSES PROCESS_ID OUT.nc [CHUNK [MAX_CHUNKS]]
(NUM_PROCESSES = 1 runs without jax.distributed; MAX_CHUNKS stops early, as if killed.)
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import slipjax.engine.cache  # noqa: E402

slipjax.engine.cache.enable()  # the test session's cache (tests/conftest.py), if it set one


def spec(chunk=4):
    import numpy as np

    from slipjax.analyses.sweep import SweepSpec

    return SweepSpec(grid={"mu": np.linspace(0.0, 0.3, 5), "k": [600.0, 6000.0, 12000.0]},
                     chunk=chunk)


if __name__ == "__main__":
    coord, nproc, pid, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    if nproc > 1:
        # generous barriers: on a loaded 2-core machine the lead, which gathers and writes
        # the dataset after the others finish, reached the shutdown barrier 300 s (the
        # default) after process 1
        jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid,
                                   local_device_ids=[0], initialization_timeout=1800,
                                   shutdown_timeout_seconds=1800)
    from slipjax.analyses.sweep import run_sweep

    chunk = int(sys.argv[5]) if len(sys.argv) > 5 else 4
    max_chunks = int(sys.argv[6]) if len(sys.argv) > 6 else None
    ds = run_sweep(spec(chunk), out, progress=False, max_chunks=max_chunks)
    print("process", jax.process_index(), "of", jax.process_count(), "done", ds is not None)
