"""Files that long work leaves behind: atomic writes, fingerprints, and finished parts
that survive an interruption (sweep chunks, tuning checkpoints).

Every file is written to a temporary name in its own folder and moved into place with
``os.replace``, so a reader (or a resumed run) sees the old file or the new one, never
half of one. A part that is damaged anyway (a disk that filled up, a copy cut short) is
not trusted: :func:`load_npz` warns and returns ``None``, and the caller computes it again.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from typing import Any, Callable

import numpy as np


def atomic_write(path: str, write: Callable[[str], Any], suffix: str = "") -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then move it onto ``path``.

    ``suffix`` ends the temporary name (``np.savez`` appends ``.npz`` to a name without it).
    The temporary file is removed if ``write`` fails."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}-", suffix=".tmp" + suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as strict JSON (no NaN), atomically and synced to disk."""
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(obj, fh, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write(path, write)


def save_npz(path: str, data: dict) -> None:
    """``numpy.savez`` of the arrays ``data``, atomically."""
    atomic_write(path, lambda tmp: np.savez(tmp, **data), suffix=".npz")


def load_npz(path: str) -> dict | None:
    """The arrays saved at ``path`` by :func:`save_npz`; ``None`` (with a warning, and the
    file removed) if the file is damaged, so that the caller computes the part again."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        warnings.warn(f"{path} is damaged ({type(e).__name__}: {e}); computing that part again",
                      RuntimeWarning, stacklevel=2)
        try:
            os.remove(path)
        except OSError:
            pass
        return None


def write_netcdf(ds, path: str):
    """Write an xarray Dataset to NetCDF-4 via h5netcdf, atomically, its numeric and
    boolean variables zlib-compressed (sweep results, transition maps)."""
    enc = {k: {"zlib": True} for k, v in ds.data_vars.items() if v.dtype.kind in "fiub"}
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf", encoding=enc), suffix=".nc")


def manifest_fingerprint(folder: str) -> str | None:
    """The ``fingerprint`` recorded in ``folder/manifest.json`` (a resumable partial
    result), or None if there is none or it is unreadable."""
    try:
        with open(os.path.join(folder, "manifest.json")) as f:
            return json.load(f).get("fingerprint")
    except (OSError, ValueError, AttributeError):
        return None


def digest(obj: Any, length: int = 16) -> str:
    """A short SHA-256 fingerprint of a JSON-able description (keys sorted)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:length]


def array_digest(tree) -> str:
    """SHA-256 of the leaves of a pytree of arrays (their dtypes, shapes and bytes)."""
    import jax

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(tree):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()
