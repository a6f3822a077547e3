"""Model and control parameters of the SLIP runner, the paper preset, and validation.

Everything a user may sweep or differentiate is a leaf of :class:`Params` (a
NamedTuple, hence a pytree): scalars for one robot, arrays of equal leading
shape for a batch. Discrete choices (compensation strategy, controller,
stance-time model) are integer leaves too, so one batch may mix them.

Static, hashable settings that fix array shapes (step size, number of strides,
loop bounds) live in :class:`SimConfig` and are ``jit``-static.

Units are SI throughout (m, kg, s, N, rad). Equation numbers refer to Han et al.,
"Hybrid control for SLIP-based robots running on unknown rough terrain",
Robotica 2014.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# Integer codes of the categorical leaves.
STRATEGIES = ("vsc", "cfc", "ric", "none")  # Section 3.4: Eqs. 14-15, 13, 12; no compensation
CONTROLLERS = ("hfc", "fixed")  # HFC (Sections 3.2-3.4), or a fixed touchdown angle (passive SLIP)
TS_MODES = ("paper", "measured")  # Ts of Eq. 6: pi sqrt(m/k), or the previous stance's duration

VSC, CFC, RIC, NONE = range(4)
HFC, FIXED = range(2)
TS_PAPER, TS_MEASURED = range(2)


class Params(NamedTuple):
    """Parameters of one SLIP runner and its controller (a pytree of scalars or arrays).

    Attributes (SI units):
        m: body mass [kg].
        k: leg spring stiffness [N/m].
        c: leg viscous damping [N s/m].
        r0: leg rest length, COM to ground at rest [m] (0.74 m for the paper: docs/model.md#paper-preset).
        g: gravitational acceleration [m/s^2].
        mu: foot-placement gain of Eq. 7 [s].
        y_des: desired apex height above the foothold [m] (Eq. 4).
        xd_des: desired forward speed [m/s] (Eq. 4); 0 for in-place hopping.
        x0: initial apex horizontal position [m].
        y0: initial apex height above the terrain under it [m].
        vx0: initial apex forward speed [m/s].
        theta_td: touchdown angle of the fixed controller [rad], from the vertical,
            positive with the foot ahead of the COM.
        dt_imp: duration of the RIC impulse [s] (Eq. 12).
        strategy: compensation strategy code, index into ``STRATEGIES``.
        controller: controller code, index into ``CONTROLLERS``.
        ts_mode: stance-time model of Eq. 6, index into ``TS_MODES``.
    """

    m: float = 23.6
    k: float = 6000.0
    c: float = 10.0
    r0: float = 0.74
    g: float = 9.81
    mu: float = 0.1
    y_des: float = 0.84
    xd_des: float = 2.8
    x0: float = 0.0
    y0: float = 0.84
    vx0: float = 2.8
    theta_td: float = 0.3
    dt_imp: float = 1e-3
    strategy: int = VSC
    controller: int = HFC
    ts_mode: int = TS_PAPER

    @classmethod
    def paper(cls, **overrides) -> "Params":
        """The preset of Table II / Section 4.1 with r0 = 0.74 m (docs/model.md#paper-preset); keyword overrides."""
        p = cls()
        return p._replace(**{k: _coerce(k, v) for k, v in overrides.items()})

    @classmethod
    def hopping(cls, **overrides) -> "Params":
        """In-place hopping of Section 4.2: xd_des = vx0 = 0, otherwise the paper preset."""
        return cls.paper(**{"xd_des": 0.0, "vx0": 0.0, **overrides})

    def replace(self, **kw) -> "Params":
        """Return a copy with some leaves replaced (names and categorical strings checked)."""
        unknown = set(kw) - set(self._fields)
        if unknown:
            raise ValueError(
                f"unknown parameter(s) {sorted(unknown)}; valid names: {', '.join(self._fields)}"
            )
        return self._replace(**{k: _coerce(k, v) for k, v in kw.items()})


FLOAT_FIELDS = tuple(f for f in Params._fields if f not in ("strategy", "controller", "ts_mode"))
INT_FIELDS = ("strategy", "controller", "ts_mode")
CHOICES = {"strategy": STRATEGIES, "controller": CONTROLLERS, "ts_mode": TS_MODES}
"""The categorical leaves and their names (a code is the index of its name)."""

# Allowed ranges: (low, high, low_inclusive, high_inclusive). Wide enough for everything
# physically meaningful, from a 0.1 kg hopper to an 80 kg human-scale model and beyond.
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "m": (0.0, 1e5, False, True),
    "k": (0.0, 1e8, False, True),
    "c": (0.0, 1e6, True, True),
    "r0": (0.0, 100.0, False, True),
    "g": (0.0, 1000.0, False, True),
    "mu": (-10.0, 10.0, True, True),
    "y_des": (0.0, 1000.0, False, True),
    "xd_des": (0.0, 1000.0, True, True),
    "x0": (-1e6, 1e6, True, True),
    "y0": (0.0, 1000.0, False, True),
    "vx0": (-1000.0, 1000.0, True, True),
    "theta_td": (-math.pi / 2, math.pi / 2, False, False),
    "dt_imp": (0.0, 1.0, False, True),
}


def _coerce(name: str, value):
    """Map categorical strings ("vsc", "fixed", "measured") to their integer codes."""
    if name in CHOICES and isinstance(value, str):
        choices = CHOICES[name]
        if value not in choices:
            raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
        return choices.index(value)
    return value


def describe_range(name: str) -> str:
    """Human-readable allowed range of a parameter, e.g. ``'0 < k <= 1e+08 N/m'``."""
    if name in CHOICES:
        return f"one of {', '.join(CHOICES[name])}"
    lo, hi, lo_inc, hi_inc = RANGES[name]
    return f"{lo:g} {'<=' if lo_inc else '<'} {name} {'<=' if hi_inc else '<'} {hi:g}"


def validate(params: Params) -> Params:
    """Check every leaf against its allowed range; raise ``ValueError`` naming the first bad one.

    Works on concrete scalars and on batched arrays (every element is checked). Runs in
    plain NumPy, before anything is traced or compiled. Returns ``params`` unchanged. The
    controller and strategy a user names are checked together by :func:`control_choice`.
    """
    for name in Params._fields:
        validate_field(name, getattr(params, name))
    return params


def control_choice(controller: str | None = None, strategy: str | None = None,
                   default: str = "vsc") -> tuple[str, str]:
    """The ``(controller, strategy)`` names of a user's choice (``None``: not given),
    completed and checked: the one rule every command applies to its ``--controller`` /
    ``--strategy`` (or ``--set controller=`` / ``strategy=``).

    The controller defaults to ``hfc``, whose strategy defaults to ``default``. The fixed
    controller applies no compensation (:func:`slipjax.model.control.compensates`), so its
    strategy is ``none``, and a strategy other than ``none`` named with it is refused
    (``ValueError``) rather than silently ignored. (A :class:`Params` leaf pair
    ``controller=FIXED, strategy=VSC``, the preset's strategy, is valid and means the same
    as ``strategy=NONE``: only a strategy that was named is refused.)
    """
    controller = "hfc" if controller is None else controller
    for name, value in (("controller", controller), ("strategy", strategy), ("strategy", default)):
        if value is not None and value not in CHOICES[name]:
            raise ValueError(f"{name} must be one of {', '.join(CHOICES[name])}; got {value!r}")
    if controller == "fixed":
        if strategy not in (None, "none"):
            raise ValueError(f"controller fixed applies no compensation: it cannot be combined "
                             f"with strategy {strategy} (leave the strategy out or give none)")
        return controller, "none"
    return controller, default if strategy is None else strategy


def validate_field(name: str, value) -> None:
    """Check one parameter (a scalar or an array of values) against its allowed range."""
    if name in INT_FIELDS:
        v = np.asarray(value)
        n = len(CHOICES[name])
        if not np.issubdtype(v.dtype, np.integer) or np.any((v < 0) | (v >= n)):
            raise ValueError(f"parameter {name}={v!r} is invalid: need {describe_range(name)}")
        return
    v = np.asarray(value, dtype=float)
    lo, hi, lo_inc, hi_inc = RANGES[name]
    bad = ~np.isfinite(v)
    bad |= (v < lo) if lo_inc else (v <= lo)
    bad |= (v > hi) if hi_inc else (v >= hi)
    if np.any(bad):
        first = v[bad].ravel()[0] if v.ndim else float(v)
        raise ValueError(f"parameter {name}={first:g} is out of range: need {describe_range(name)}")


MAX_TRIPS = 10**6
"""Default bound on the RK4 iterations of one stance (a sample needing more: ``trip_limit``)."""


class SimConfig(NamedTuple):
    """Static settings of a simulation (hashable; fixes array shapes and loop bounds).

    Attributes:
        n_strides: number of strides to simulate (apex to apex), >= 1.
        tol: the accuracy contract (docs/model.md#accuracy) [m, m/s]: each sample's stance step is chosen
            for that sample (:func:`slipjax.model.accuracy.stance_step`) so that its apex heights
            and speeds stay within ``tol`` of the exact solution over the run; the edges
            (:func:`slipjax.run`, sweeps) check it with a companion run at twice the step
            and refine the step of a sample that misses it. ``1e-10 <= tol <= 1e-2``.
        dt: ``None`` (the default: the step follows from ``tol``), or a forced stance RK4
            step [s] for every sample (reproducible comparisons). A sample whose forced step
            is too coarse for its own time scales ends with status ``step_too_coarse``.
            Flight is closed form (it is ballistic, so RK4 would be exact there anyway).
        max_flight: a flight longer than this fails with ``no_touchdown`` [s].
        max_stance: a stance longer than this fails with ``no_liftoff`` [s].
        max_stance_steps: bound on RK4 iterations per stance (event redos included);
            ``None`` derives it per sample from ``max_stance / h`` (at most
            :data:`MAX_TRIPS`). A stance that would need more fails with ``trip_limit``,
            never silently truncated.
        loop: ``"while"`` (stops when every sample has lifted off; forward mode and
            plain simulation), ``"adjoint"`` (the same loops, run without derivatives,
            recording each trip; reverse mode walks them backwards with the VJP of one
            RK4 step at each accepted one: the default of :func:`slipjax.analyses.gradients.scan_config`) or
            ``"scan"`` (exactly ``scan_trips`` masked, checkpointed trips; reverse-mode
            differentiable by plain ``jax.grad``, kept for comparison).
        save_stance: number of stance states saved per stride for plots (0: none).
        newton_max: at most this many Newton refinements of an event time.
        scan_trips: with ``loop="scan"`` or ``"adjoint"``, the trip bounds of the three
            stance segments (compression, RIC impulse, decompression; with ``"adjoint"``
            also the length of the recorded-step buffers); ``None`` uses
            ``max_stance_steps`` for each. :func:`slipjax.analyses.gradients.scan_config` derives
            tight ones from the parameters; a stance that needs more fails with
            ``trip_limit``.
        locate: locate events inside the step (the default). ``False`` snaps every event
            to the end of the step that crosses it: only for demonstrating why that is
            wrong (tests, gradient checks).
        ground_window: terrain edges that the stance fall guard sees, from ``r0 / 4``
            behind the touchdown position on (exact while the COM crosses at most this
            many edges in a stance: for the paper robot, which travels about 0.45 m in a
            stance, cells down to about 12 cm wide). Larger is exact on finer ground and
            costs a little speed.
        impulse: compile the RIC impulse segment of the stance (Eq. 12). ``False`` leaves
            it out of the compiled program, which is exact when no sample of the batch
            uses ``strategy='ric'`` (the segment does nothing for the others) and traces
            and compiles about a third less (two stance loops instead of three); the
            edges set it from the batch (:func:`impulse_for`, which refuses a RIC sample
            with ``impulse=False``).
        checkpoint_strides: with ``loop="adjoint"`` (reverse mode), keep only the apex
            state between strides and run each stride's forward loops again in the
            backward pass (``jax.checkpoint`` of the stride), instead of storing every
            stride's recorded steps: memory then grows with strides by one apex state
            each, not by their steps. Measured (batch 256, 30 strides, ``mu``; docs/performance.md,
            "Reverse mode with checkpointed strides"; the table's rows of 2026-12-24): memory
            3.6x -> 1.1x the forward objective's, time 1.1-1.8x. ``loop="scan"`` always
            checkpoints its strides.
    """

    n_strides: int = 30
    dt: float | None = None
    tol: float = 1e-6
    max_flight: float = 2.0
    max_stance: float = 2.0
    max_stance_steps: int | None = None
    loop: str = "while"
    save_stance: int = 0
    newton_max: int = 4
    ground_window: int = 6
    scan_trips: tuple | None = None
    locate: bool = True
    impulse: bool = True
    checkpoint_strides: bool = False

    def trip_bound(self) -> int:
        """The static bound on iterations per stance (the per-sample bound is :meth:`stance_steps`)."""
        return int(self.max_stance_steps) if self.max_stance_steps is not None else MAX_TRIPS

    def stance_steps(self, h):
        """The bound on iterations per stance of a sample with step ``h`` [s] (int32, traced)."""
        import jax.numpy as jnp

        if self.max_stance_steps is not None:
            return jnp.int32(self.max_stance_steps) + 0 * jnp.asarray(h, jnp.int32)
        n = jnp.ceil(self.max_stance / h) + 48
        return jnp.minimum(n, MAX_TRIPS).astype(jnp.int32)

    def check(self) -> "SimConfig":
        """Validate the settings; raise ``ValueError`` naming the bad one."""
        if not (isinstance(self.n_strides, (int, np.integer)) and 1 <= self.n_strides <= 100000):
            raise ValueError(f"n_strides={self.n_strides!r} is out of range: need 1 <= n_strides <= 100000")
        if self.dt is not None and not (0.0 < float(self.dt) <= 0.05):
            raise ValueError(f"dt={self.dt!r} is out of range: need 0 < dt <= 0.05 s")
        if not (1e-10 <= float(self.tol) <= 1e-2):
            raise ValueError(f"tol={self.tol!r} is out of range: need 1e-10 <= tol <= 0.01 (m, m/s)")
        for name in ("max_flight", "max_stance"):
            v = float(getattr(self, name))
            if not (0.0 < v <= 1000.0):
                raise ValueError(f"{name}={v!r} is out of range: need 0 < {name} <= 1000 s")
        if self.max_stance_steps is not None and not (1 <= int(self.max_stance_steps) <= 10**7):
            raise ValueError("max_stance_steps must be None or 1 <= max_stance_steps <= 1e7")
        if self.loop not in ("while", "scan", "adjoint"):
            raise ValueError(f"loop={self.loop!r} is invalid: need one of while, scan, adjoint")
        if not (0 <= int(self.save_stance) <= 100000):
            raise ValueError("save_stance must satisfy 0 <= save_stance <= 100000")
        if not (1 <= int(self.ground_window) <= 4096):
            raise ValueError("ground_window must satisfy 1 <= ground_window <= 4096")
        if self.scan_trips is not None and (len(self.scan_trips) != 3 or min(self.scan_trips) < 1):
            raise ValueError("scan_trips must be None or three positive trip counts")
        if not (1 <= int(self.newton_max) <= 20):
            raise ValueError("newton_max must satisfy 1 <= newton_max <= 20")
        if not isinstance(self.impulse, (bool, np.bool_)):
            raise ValueError(f"impulse={self.impulse!r} is invalid: need True or False")
        if not isinstance(self.checkpoint_strides, (bool, np.bool_)):
            raise ValueError(f"checkpoint_strides={self.checkpoint_strides!r} is invalid: need True or False")
        return self


def impulse_for(params: Params, config: SimConfig) -> SimConfig:
    """``config`` with ``impulse`` set from the batch ``params`` (NumPy leaves): ``False``
    when no sample uses RIC, so that the impulse segment is not compiled (see
    :class:`SimConfig`). A RIC sample under a config that says ``impulse=False`` is refused
    (``ValueError``)."""
    uses = bool(np.any(np.asarray(params.strategy) == RIC))
    if uses and not config.impulse:
        raise ValueError("impulse=False leaves out the RIC impulse segment, but a sample uses "
                         "strategy='ric': need impulse=True")
    return config._replace(impulse=uses)
