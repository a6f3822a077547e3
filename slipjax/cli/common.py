"""What every ``slipjax`` command shares: its errors, argument types and checks.

The conventions of the command line: every command-line error raises
:class:`UsageError`, which :func:`slipjax.cli.main` reports as one line
``slipjax: error: ...`` on stderr with exit status 2 (no traceback), found before anything
is compiled. This module holds the parsing and checking the commands have in common
(number and count arguments, ``--set NAME=VALUE``, ``--grid``/``--zip`` axes, the TOML
config files of ``sweep`` and ``tune``, the output paths, the accuracy options) and
re-exports the name tables they need from their one home (:mod:`slipjax.model.params`,
:mod:`slipjax.model.terrain`, :mod:`slipjax.model.records`, :mod:`slipjax.model.scenarios`). It imports no
command module and no plotting.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile

import numpy as np

from ..model.params import CHOICES as CATEGORICAL  # categorical parameter -> its names
from ..model.params import CONTROLLERS, FLOAT_FIELDS, STRATEGIES, TS_MODES, SimConfig, control_choice
from ..model.records import OK, PARAM_UNITS, STATUSES, STEP_TOO_COARSE
from ..model.scenarios import NAMES as SCENARIOS
from ..model.terrain import KINDS as TERRAIN_KINDS
from ..model.terrain import (RANDOM_KINDS, SCALE_SETTINGS, SIGMA_DEFAULT, TRAINING_KINDS, check_ground,
                       check_scale, takers)
from ..model.terrain import RANDOM_SETTINGS as TERRAIN_SETTINGS  # --set names that go to the terrain

__all__ = [
    "AMPLITUDE_MAX", "CATEGORICAL", "CONTROLLERS", "OK", "PARAM_UNITS", "PROG", "RANDOM_KINDS",
    "SCENARIOS", "SET_NAMES", "STATUSES", "STEP_TOO_COARSE", "STRATEGIES", "TERRAIN_KINDS",
    "TERRAIN_SETTINGS", "TOL_DEFAULT", "TRAINING_KINDS", "TS_MODES", "Parser", "UsageError",
    "accuracy_config", "add_accuracy_options", "axis_items", "check_json_path", "check_out_dir",
    "check_terrain_sets", "config_axis", "config_error", "control_of", "count", "load_config", "number",
    "parse_sets", "warn_coarse",
]

PROG = "slipjax"
SET_NAMES = FLOAT_FIELDS + tuple(CATEGORICAL) + TERRAIN_SETTINGS
"""The names ``--set`` takes: the float parameters, the categorical ones, the terrain's."""
AMPLITUDE_MAX = 10.0  # [m]


class UsageError(Exception):
    """A bad command line: reported as one line ``slipjax: error: ...``, exit status 2."""


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors raise :class:`UsageError` instead of printing usage."""

    def error(self, message):
        """Raise :class:`UsageError` (argparse would print the usage and exit)."""
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ----------------------------------------------------------------- argument types


def number(text: str) -> float:
    """An argparse type: a float, or the error ``'x' is not a number``."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def count(text: str) -> int:
    """An argparse type: an integer, or the error ``'x' is not an integer``."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


# ------------------------------------------------------------------ --set and axes


def parse_sets(items: list[str]) -> dict[str, object]:
    """Parse ``--set NAME=VALUE`` items into a dict (later items win).

    Model parameters become floats, ``strategy``/``controller``/``ts_mode`` stay strings,
    ``seed`` an integer >= 0, ``amplitude`` a float in [0, 10] m and ``sigma`` / ``a``
    (stochastic ground, mutually exclusive) floats in (0, 1] m. Raises
    :class:`UsageError` for an unknown name (listing the valid ones) or a bad value.
    """
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name:
            raise UsageError(f"--set needs NAME=VALUE, got {item!r}")
        if name not in SET_NAMES:
            raise UsageError(f"unknown parameter {name!r} in --set {item}; valid names: "
                             + ", ".join(SET_NAMES))
        if name in CATEGORICAL:
            if text not in CATEGORICAL[name]:
                raise UsageError(f"--set {item}: {name} must be one of "
                                 + ", ".join(CATEGORICAL[name]))
            out[name] = text
            continue
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"--set {item}: {text!r} is not a number") from None
        if name == "seed":
            if not (math.isfinite(value) and value == int(value) and 0 <= value < 2**63):
                raise UsageError(f"--set {item}: seed must be an integer >= 0")
            out[name] = int(value)
        elif name == "amplitude":
            if not (math.isfinite(value) and 0.0 <= value <= AMPLITUDE_MAX):
                raise UsageError(f"--set {item}: amplitude={value:g} is out of range: need "
                                 f"0 <= amplitude <= {AMPLITUDE_MAX:g} m")
            out[name] = value
        elif name in SCALE_SETTINGS:
            try:
                out[name] = check_scale(name, value)
            except ValueError as e:
                raise UsageError(f"--set {item}: {e}") from None
        else:
            out[name] = value
    if all(s in out for s in SCALE_SETTINGS):
        raise UsageError("--set sigma and --set a are mutually exclusive: sigma [m] for Gaussian "
                         "ground, a [m] for uniform ground on [-a, a]; give one of them")
    return out


def control_of(controller: str | None, strategy: str | None, default: str = "vsc") -> tuple[str, str]:
    """:func:`slipjax.model.params.control_choice` of a command line (``None``: not given): the
    controller and strategy names, or its refusal as a :class:`UsageError`."""
    try:
        return control_choice(controller, strategy, default)
    except ValueError as e:
        raise UsageError(str(e)) from None


def take_sets(args, sets: dict, pairs) -> None:
    """Move each ``--set NAME=VALUE`` of ``pairs`` (``(name, option)``) onto ``args.option``,
    refusing a value that contradicts the flag ``--option`` given beside it."""
    for name, option in pairs:
        if name in sets:
            given = getattr(args, option)
            if given is not None and given != sets[name]:
                raise UsageError(f"--set {name}={sets[name]} contradicts --{option} {given}")
            setattr(args, option, sets.pop(name))


def add_ground_options(p) -> None:
    """``--sigma`` / ``--a``: the stochastic ground of docs/model.md#stochastic-ground (mutually exclusive)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sigma", type=float, default=None, metavar="M",
                   help=f"standard deviation of Gaussian ground changes [m] (default {SIGMA_DEFAULT:g})")
    g.add_argument("--a", type=float, default=None, metavar="M",
                   help="half-width of uniform ground changes on [-a, a] [m]")


def ground_of(args, sets: dict) -> tuple[str, float]:
    """``(dist, scale)`` of the stochastic ground from ``--sigma`` / ``--a`` and their
    ``--set sigma=`` / ``--set a=`` (taken out of ``sets``), checked; Gaussian with
    :data:`~slipjax.model.terrain.SIGMA_DEFAULT` if neither is given."""
    take_sets(args, sets, (("sigma", "sigma"), ("a", "a")))
    if args.sigma is not None and args.a is not None:
        raise UsageError("--sigma and --a are mutually exclusive: give one of them")
    dist, scale = (("uniform", args.a) if args.a is not None
                   else ("gauss", SIGMA_DEFAULT if args.sigma is None else args.sigma))
    try:
        return dist, check_ground(dist, scale)
    except ValueError as e:
        raise UsageError(f"--{'a' if dist == 'uniform' else 'sigma'}: {e}") from None


def check_terrain_sets(names, kinds, where: str) -> None:
    """Raise :class:`UsageError` if a terrain setting of ``--set`` (``names``) is read by
    none of the terrain ``kinds`` in use (``where`` says which, e.g. ``scenario flat``)."""
    kinds = {str(k) for k in kinds}
    for name in names:
        if not kinds & set(takers(name)):
            raise UsageError(f"--set {name}: only the {_either(takers(name))} terrain"
                             f"{'s take' if len(takers(name)) > 1 else ' takes'} it, not {where}")


def _either(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def axis_items(items: list[str], flag: str) -> dict[str, object]:
    """Parse ``--grid`` / ``--zip`` items ``NAME=VALUES`` into name -> values (in order)."""
    from ..analyses.sweep import SweepError, linspace_axis

    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name:
            raise UsageError(f"{flag} needs NAME=VALUES, got {item!r}")
        if name in out:
            raise UsageError(f"{flag} {name}: axis {name!r} is given twice")
        try:
            out[name] = linspace_axis(text)
        except SweepError as e:
            raise UsageError(f"{flag} {name}: {e}") from None
    return out


def config_axis(name: str, value, where: str):
    """An axis of a config file: a string (as on the command line), a list, or a scalar."""
    from ..analyses.sweep import SweepError, linspace_axis

    if isinstance(value, str):
        try:
            return linspace_axis(value.strip())
        except SweepError as e:
            raise UsageError(f"{where}: axis {name}: {e}") from None
    if isinstance(value, list):
        if not all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
            raise UsageError(f"{where}: axis {name}: values must be numbers or names")
        return value
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [value]
    raise UsageError(f"{where}: axis {name}: need a string like \"0:0.3:12\" or a list")


# --------------------------------------------------------------------- config files


def load_config(path: str, keys) -> list[tuple[str, str, object]]:
    """Read a TOML config file (``slipjax sweep CONFIG.toml``, ``slipjax tune CONFIG.toml``).

    Returns its top-level items as ``(key as written, key with '-' read as '_', value)``;
    the command checks the values. Raises :class:`UsageError`, worded
    ``config file PATH: ...``, for a missing or unreadable file, invalid TOML, or a key
    not in ``keys`` (listing them).
    """
    where = f"config file {path}"
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise UsageError(f"{where}: reading TOML needs Python >= 3.11 or the tomli "
                             f"package") from None
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"{where}: no such file") from None
    except OSError as e:
        raise UsageError(f"{where}: cannot read it ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{where}: invalid TOML ({' '.join(str(e).split())})") from None
    items = []
    for key, value in raw.items():
        k = key.replace("-", "_")
        if k not in keys:
            raise UsageError(f"{where}: unknown key {key!r}; valid keys: " + ", ".join(keys))
        items.append((key, k, value))
    return items


# --------------------------------------------------------------------- output paths


def check_out_dir(path: str) -> str:
    """Create ``path`` if needed and check that a file can be written in it."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".slipjax-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror or e})") from None
    return path


def check_json_path(path: str) -> str:
    """Check that ``path`` can be written (its folder exists and is writable)."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise UsageError(f"--json {path}: is a directory")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".slipjax-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"--json {path}: cannot write there ({e.strerror or e})") from None
    return path


# ------------------------------------------------------------------------- accuracy


TOL_DEFAULT = SimConfig._field_defaults["tol"]
"""The accuracy of a command given neither ``--tol`` nor ``--dt`` [m, m/s]."""


def add_accuracy_options(p) -> None:
    """``--tol`` and ``--dt``, the same on every command that simulates (docs/model.md#accuracy); both
    default to ``None`` (not given), for :func:`accuracy_config`."""
    p.add_argument("--tol", type=number, default=None, metavar="TOL",
                   help="accuracy: every apex height and speed within TOL (m, m/s) of the exact "
                        f"solution; each sample's stance step is chosen for it (default: {TOL_DEFAULT:g})")
    p.add_argument("--dt", type=number, default=None, metavar="S",
                   help="force one stance RK4 step [s] for every sample instead of --tol (a sample "
                        "it is too coarse for ends with status step_too_coarse)")


def accuracy_config(dt: float | None, tol: float | None, note: str = "", **settings) -> SimConfig:
    """The checked :class:`SimConfig` of a command's ``--dt`` and ``--tol`` (``None``: not
    given) and its other ``settings`` (``n_strides``): the one rule of every command that
    simulates. Either chooses the stance step: ``--tol`` for each sample from its accuracy,
    ``--dt`` one forced step (no tolerance is then met or checked), so the two together are
    refused rather than ``--dt`` silently winning; with neither, the step follows from
    :data:`TOL_DEFAULT`. ``note`` ends the refusal (e.g. which came from a config file).
    Raises :class:`UsageError`, worded with the flags."""
    if dt is not None and tol is not None:
        raise UsageError(f"--tol {tol:g} and --dt {dt:g} cannot be given together{note}: --tol "
                         "chooses each sample's stance step for that accuracy, --dt forces one "
                         "step for every sample; give one of them")
    try:
        return SimConfig(dt=dt, tol=TOL_DEFAULT if tol is None else tol, **settings).check()
    except ValueError as e:
        raise config_error(e) from None


def config_error(e: ValueError) -> UsageError:
    """A :class:`SimConfig` error in the command line's words."""
    msg = str(e).replace("n_strides=", "--strides ").replace("dt=", "--dt ").replace("tol=", "--tol ")
    return UsageError(msg)


def warn_coarse(status) -> None:
    """Tell how many samples a forced ``--dt`` was too coarse for (status ``step_too_coarse``)."""
    n = int(np.sum(np.asarray(status) == STEP_TOO_COARSE))
    if n:
        print(f"{PROG}: warning: --dt is too coarse for {n} sample(s) (status step_too_coarse: "
              "not simulated); leave --dt out to choose the step from --tol", file=sys.stderr)


def write_outputs(ds, nc: str, png: str | None = None, figure: str | None = None,
                  nc_written: bool = False) -> int:
    """Write the dataset ``ds`` to ``nc`` (unless ``nc_written``: it is there already) and,
    with ``figure`` (the name of a function of :mod:`slipjax.plot`, imported only then), its
    figure ``figure(ds, png)``; then print what was written. Returns 0, or 1 after one error
    line if a file could not be written (the commands' exit status)."""
    from ..engine.store import write_netcdf

    try:
        if not nc_written:
            write_netcdf(ds, nc)
        written = [nc]
        if figure is not None:
            from .. import plot

            getattr(plot, figure)(ds, png)
            written.append(png)
    except OSError as e:
        print(f"{PROG}: error: could not write the result: {e}", file=sys.stderr)
        return 1
    print("wrote: " + ", ".join(written))
    return 0
