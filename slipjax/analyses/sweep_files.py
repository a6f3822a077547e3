"""A sweep's files: the folder of finished chunks beside its result (``OUT`` +
:data:`slipjax.engine.store.PARTIAL`), its manifest and fingerprint, and the waits of
processes that share it."""

from __future__ import annotations

import os
import shutil
import time

from ..engine import store as files
from .sweep_spec import SweepError, SweepSpec


def chunk_path(out: str, i: int) -> str:
    """The file of chunk ``i`` of the sweep whose result is ``out``."""
    return os.path.join(files.partial_dir(out), f"chunk_{i:06d}.npz")


def read_fingerprint(out: str) -> str | None:
    """The fingerprint recorded in the result file ``out`` (refused if unreadable)."""
    import xarray as xr

    try:
        with xr.open_dataset(out, engine="h5netcdf") as ds:
            return str(ds.attrs.get("fingerprint", ""))
    except Exception as e:  # noqa: BLE001 - any unreadable file is refused the same way
        raise SweepError(f"{out} exists but is not a readable slipjax result ({type(e).__name__}); "
                         "use --overwrite to replace it") from None


def prepare_files(spec: SweepSpec, out: str, overwrite: bool, fp: str, n_chunks: int, lead: bool):
    """Make (the lead process) or wait for (the others) the partial folder of a sweep with
    fingerprint ``fp``; a folder of a different sweep is refused unless ``overwrite``."""
    part = files.partial_dir(out)
    if overwrite and lead:
        if os.path.exists(out):
            os.remove(out)
        shutil.rmtree(part, ignore_errors=True)
    manifest = os.path.join(part, "manifest.json")
    if not lead:
        # the lead makes the folder and then writes the manifest: wait for the manifest
        # of this sweep (a folder seen before its manifest is no mismatch)
        try:
            wait_for(lambda: os.path.exists(manifest) and files.manifest_fingerprint(part) == fp,
                      MANIFEST_WAIT)
        except SweepError:
            raise SweepError(f"{part}/ holds no manifest of this sweep after {MANIFEST_WAIT:g} s: "
                             "the lead process (process 0) failed, or the folder holds a "
                             "different sweep") from None
        return
    if os.path.isdir(part):
        if files.manifest_fingerprint(part) != fp:
            raise SweepError(f"{part}/ holds a partial result of a different sweep; "
                             "use --overwrite to discard it")
    else:
        os.makedirs(part, exist_ok=True)
        files.write_json(manifest, {"fingerprint": fp, "n_chunks": n_chunks, "chunk": spec.chunk})


MANIFEST_WAIT = 600.0  # [s] how long a non-lead process waits for the lead's manifest


def wait_for(cond, timeout: float):
    """Poll ``cond()`` every 0.2 s until it holds; :class:`SweepError` after ``timeout`` s."""
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise SweepError("timed out waiting for the other processes' chunks")
        time.sleep(0.2)


def check_out(out: str):
    """Refuse a result path whose folder is missing or not writable."""
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise SweepError(f"cannot write {out}: {parent} is not a writable directory")
