"""Run a small sweep as one process of a ``jax.distributed`` group (used by test_sweep.py).

Usage: python sweep_worker.py COORDINATOR NUM_PROCESSES PROCESS_ID OUT.nc
(NUM_PROCESSES = 1 runs without jax.distributed.)
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)


def spec():
    import numpy as np

    from slipjax.sweep import SweepSpec

    return SweepSpec(grid={"mu": np.linspace(0.0, 0.3, 5), "k": [600.0, 6000.0, 12000.0]},
                     chunk=4)


if __name__ == "__main__":
    coord, nproc, pid, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    if nproc > 1:
        jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid,
                                   local_device_ids=[0])
    from slipjax.sweep import run_sweep

    ds = run_sweep(spec(), out, progress=False)
    print("process", jax.process_index(), "of", jax.process_count(), "done", ds is not None)
