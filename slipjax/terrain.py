"""Terrain as data: piecewise-linear ground with jumps, one pytree type for every kind.

A terrain is ``n`` increasing edges and ``n + 1`` cells. Cell 0 is ``(-inf, edges[0])``,
cell ``i`` is ``[edges[i-1], edges[i])`` and cell ``n`` is ``[edges[n-1], inf)``. On cell
``i`` the height is ``heights[i] + slopes[i] * (x - edges[i-1])`` (cell 0 and cell ``n``
have zero slope, so past the last edge the last height continues). Piecewise-constant
ground (``slopes == 0``, jumps at edges, right-continuous) and continuous piecewise-linear
ground are both special cases, so a batch can mix them freely: stack terrains of one size
(:func:`pad` and :func:`stack`).

The controller never reads the terrain; only the physics does (touchdown, footholds and
the fall guard). Constructors return NumPy arrays (float64); the simulator casts them.
Units: metres.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import numpy as np

import jax.numpy as jnp
from jax import lax

_FAR = 1e3  # spacing of padding edges beyond the last real one [m]


class Terrain(NamedTuple):
    """Ground profile (a pytree). ``edges``: (n,) [m]; ``heights``, ``slopes``: (n+1,) [m], [-]."""

    edges: np.ndarray
    heights: np.ndarray
    slopes: np.ndarray

    @property
    def n_edges(self) -> int:
        return int(np.shape(self.edges)[-1])


def _make(edges, heights, slopes=None) -> Terrain:
    edges = np.asarray(edges, dtype=float).reshape(-1)
    heights = np.asarray(heights, dtype=float).reshape(-1)
    slopes = np.zeros_like(heights) if slopes is None else np.asarray(slopes, float).reshape(-1)
    if edges.size < 1:
        raise ValueError("terrain needs at least one edge")
    if heights.shape != (edges.size + 1,) or slopes.shape != heights.shape:
        raise ValueError(
            f"terrain heights and slopes need shape ({edges.size + 1},) for {edges.size} edges; "
            f"got {heights.shape} and {slopes.shape}"
        )
    if not (np.all(np.isfinite(edges)) and np.all(np.isfinite(heights)) and np.all(np.isfinite(slopes))):
        raise ValueError("terrain edges, heights and slopes must be finite")
    if np.any(np.diff(edges) <= 0):
        raise ValueError("terrain edges must be strictly increasing")
    if slopes[0] != 0 or slopes[-1] != 0:
        raise ValueError("terrain slopes of the first and last (unbounded) cells must be 0")
    return Terrain(edges, heights, slopes)


def flat(height: float = 0.0) -> Terrain:
    """Flat ground at ``height`` [m]."""
    return _make([0.0], [height, height])


def sunken(depth: float = 0.05, start: float = 16.0, stop: float = 32.0) -> Terrain:
    """A pit of ``depth`` [m] for ``start <= x < stop`` (Section 4.4; SPEC: 50 mm, 16-32 m)."""
    if not stop > start:
        raise ValueError(f"sunken terrain needs stop > start; got start={start}, stop={stop}")
    return _make([start, stop], [0.0, -depth, 0.0])


def stairs(step: float = -0.15, length: float = 10.0, n_steps: int = 4, start: float = 10.0) -> Terrain:
    """Stairs: the height changes by ``step`` [m] at ``start + i * length`` (i < n_steps).

    ``step < 0`` is stairs down (Section 4.5; SPEC: -0.15 m at 10, 20, 30, 40 m),
    ``step > 0`` stairs up.
    """
    if n_steps < 1 or length <= 0:
        raise ValueError("stairs need n_steps >= 1 and length > 0")
    edges = start + length * np.arange(n_steps)
    return _make(edges, step * np.arange(n_steps + 1))


def _rough_heights(seed: int, amplitude: float, n_cells: int) -> np.ndarray:
    if amplitude < 0 or not np.isfinite(amplitude):
        raise ValueError(f"amplitude={amplitude} is out of range: need amplitude >= 0 m")
    rng = np.random.default_rng(int(seed))
    return rng.uniform(-amplitude, amplitude, size=n_cells)


def rough(seed: int = 0, amplitude: float = 0.02, x_max: float = 60.0, start: float = 2.0,
          cell: float = 0.25) -> Terrain:
    """Random piecewise-constant ground: cells ``cell`` [m] wide from ``start``, heights
    uniform in ``[-amplitude, amplitude]`` from ``seed``; flat (0) before ``start``, and
    the last cell's height continues past ``x_max``."""
    n = max(1, int(np.ceil((x_max - start) / cell)))
    edges = start + cell * np.arange(n + 1)
    h = _rough_heights(seed, amplitude, n)
    return _make(edges, np.concatenate([[0.0], h, h[-1:]]))


def rough_smooth(seed: int = 0, amplitude: float = 0.02, x_max: float = 60.0, start: float = 2.0,
                 cell: float = 0.25) -> Terrain:
    """Continuous ground through the same heights as :func:`rough` with the same seed.

    The knot at edge ``j`` carries the height of the rough cell to its left (0 at
    ``start``) and knots are joined linearly, so the ground is continuous and gradients
    through footholds exist everywhere.
    """
    n = max(1, int(np.ceil((x_max - start) / cell)))
    edges = start + cell * np.arange(n + 1)
    knots = np.concatenate([[0.0], _rough_heights(seed, amplitude, n)])  # value at each edge
    return profile(edges, knots, linear=True)


def profile(edges: Sequence[float], heights: Sequence[float], linear: bool = False) -> Terrain:
    """A user's own profile.

    Piecewise constant (``linear=False``): ``heights`` has one entry per cell, ``len(edges)+1``.
    Piecewise linear (``linear=True``): ``heights`` are the values at the ``edges`` (knots),
    joined linearly, constant outside the first and last knot.
    """
    edges = np.asarray(edges, float).reshape(-1)
    heights = np.asarray(heights, float).reshape(-1)
    if not linear:
        return _make(edges, heights)
    if heights.shape != edges.shape:
        raise ValueError(f"a linear profile needs one height per edge; got {heights.size} for {edges.size}")
    slopes = np.zeros(edges.size + 1)
    if edges.size > 1:
        slopes[1:-1] = np.diff(heights) / np.diff(edges)
    cell_h = np.concatenate([[heights[0]], heights])
    return _make(edges, cell_h, slopes)


# ------------------------------------------------------------------- the named kinds


class Kind(NamedTuple):
    """A named terrain kind: ``build(seed, amplitude, step, x_max)`` returns its
    :class:`Terrain`; ``settings`` are the ones it reads (of :data:`SETTINGS`); ``random``:
    one profile per seed; ``smooth``: continuous ground (gradients through the footholds
    exist everywhere); ``description``: one line (the scenario of the same name says it)."""

    name: str
    build: Callable[..., Terrain]
    settings: tuple
    random: bool
    smooth: bool
    description: str


SETTINGS = {
    "seed": ("1", 0, "random seed of a random terrain"),
    "amplitude": ("m", 0.02, "height amplitude of a random terrain, heights in [-a, a]"),
    "step": ("m", None, "stair height or pit depth (kind-specific default)"),
}
"""Terrain settings: name -> (unit, default, meaning)."""

REGISTRY = {k.name: k for k in (
    Kind("flat", lambda seed, amplitude, step, x_max: flat(), (), False, True,
         "running at 2.8 m/s on flat ground (Section 4.3, Fig. 11)"),
    Kind("sunken", lambda seed, amplitude, step, x_max: sunken(depth=0.05 if step is None else abs(step)),
         ("step",), False, False, "a 50 mm pit for 16 m <= x < 32 m (Section 4.4, Fig. 13)"),
    Kind("stairs-down", lambda seed, amplitude, step, x_max: stairs(step=-0.15 if step is None else -abs(step)),
         ("step",), False, False, "150 mm steps down at x = 10, 20, 30, 40 m (Section 4.5, Fig. 15)"),
    Kind("stairs-up", lambda seed, amplitude, step, x_max: stairs(step=0.10 if step is None else abs(step)),
         ("step",), False, False, "100 mm steps up at x = 10, 20, 30, 40 m"),
    Kind("rough", lambda seed, amplitude, step, x_max: rough(seed, amplitude, x_max=x_max),
         ("seed", "amplitude"), True, False,
         "random piecewise-constant ground, 0.25 m cells, +-amplitude (default 20 mm)"),
    Kind("rough-smooth", lambda seed, amplitude, step, x_max: rough_smooth(seed, amplitude, x_max=x_max),
         ("seed", "amplitude"), True, True, "the same heights joined linearly (continuous ground)"),
)}
"""Every named terrain kind (SPEC §5). A new kind is one entry here plus its builder."""
KINDS = tuple(REGISTRY)
RANDOM_KINDS = tuple(k for k, v in REGISTRY.items() if v.random)
TRAINING_KINDS = tuple(sorted(KINDS, key=lambda k: (not REGISTRY[k].random, not REGISTRY[k].smooth)))
"""The kinds in the order tuning offers them: random ones first, smooth ones first."""
RANDOM_SETTINGS = tuple(s for s in SETTINGS if any(s in REGISTRY[k].settings for k in RANDOM_KINDS))


def build(kind: str, *, seed: int = 0, amplitude: float = 0.02, step: float | None = None,
          x_max: float = 60.0) -> Terrain:
    """Terrain of a named kind (:data:`REGISTRY`, SPEC §5). ``step``: the stair height or
    pit depth [m] (kind-specific default); ``seed`` and ``amplitude`` [m] of a random kind;
    ``x_max`` [m]: how far a random profile must reach."""
    if kind not in REGISTRY:
        raise ValueError(f"terrain must be one of {', '.join(KINDS)}; got {kind!r}")
    return REGISTRY[kind].build(seed, amplitude, step, x_max)


def pad(terrain: Terrain, n_edges: int) -> Terrain:
    """Pad to ``n_edges`` edges with far-away edges that change nothing."""
    e, h, s = (np.asarray(a, float) for a in terrain)
    extra = n_edges - e.size
    if extra < 0:
        raise ValueError(f"cannot pad a terrain of {e.size} edges to {n_edges}")
    if extra == 0:
        return Terrain(e, h, s)
    new_e = e[-1] + _FAR * np.arange(1, extra + 1)
    return Terrain(np.concatenate([e, new_e]), np.concatenate([h, np.repeat(h[-1], extra)]),
                   np.concatenate([s, np.zeros(extra)]))


def stack(terrains: Sequence[Terrain], n_edges: int | None = None) -> Terrain:
    """Stack terrains into one batched Terrain (leading axis), padded to a common size
    (``n_edges``, or the largest of them)."""
    n = max(t.n_edges for t in terrains) if n_edges is None else n_edges
    padded = [pad(t, n) for t in terrains]
    return Terrain(*(np.stack(a) for a in zip(*padded)))


def height(terrain: Terrain, x):
    """Terrain height h(x) [m] (right-continuous at edges). Traceable; one terrain, any x shape."""
    i = jnp.searchsorted(terrain.edges, x, side="right", method="scan_unrolled")
    left = terrain.edges[jnp.maximum(i - 1, 0)]
    return terrain.heights[i] + terrain.slopes[i] * (x - left)


class Window(NamedTuple):
    """The ground near one foothold, for fast lookups inside the stance loop.

    ``size`` edges ``edges`` and, per cell, the line ``h = a + b x``; the first cell's line
    is ``(a0, b0)`` and crossing edge ``j`` adds ``(da[j], db[j])``. A lookup is ``size``
    compares and multiply-adds, with no gather (gathers are slow under ``vmap``).
    """

    edges: jnp.ndarray
    a0: jnp.ndarray
    b0: jnp.ndarray
    da: jnp.ndarray
    db: jnp.ndarray


def window(terrain: Terrain, x_left, size: int) -> Window:
    """The ``size`` edges from the cell containing ``x_left`` on. Traceable; one terrain.

    Exact for ``x_left <= x`` up to the window's last edge and beyond it as long as at most
    ``size`` edges lie in ``[x_left, x]``; past that the window's last line continues.
    """
    e, H, S = terrain.edges, terrain.heights, terrain.slopes
    left = jnp.concatenate([e[:1], e])
    a = H - S * left
    far = e[-1] + _FAR * jnp.arange(1, size + 1, dtype=e.dtype)
    e_pad = jnp.concatenate([e, far])
    a_pad = jnp.concatenate([a, jnp.repeat(a[-1:], size)])
    b_pad = jnp.concatenate([S, jnp.zeros(size, S.dtype)])
    i0 = jnp.searchsorted(e, x_left, side="right")
    ew = lax.dynamic_slice(e_pad, (i0,), (size,))
    aw = lax.dynamic_slice(a_pad, (i0,), (size + 1,))
    bw = lax.dynamic_slice(b_pad, (i0,), (size + 1,))
    return Window(ew, aw[0], bw[0], jnp.diff(aw), jnp.diff(bw))


def window_height(w: Window, x):
    """h(x) [m] from a :class:`Window` (right-continuous at edges)."""
    on = (x >= w.edges).astype(w.da.dtype)
    return w.a0 + w.b0 * x + jnp.sum(on * (w.da + w.db * x), axis=0)


def height_np(terrain: Terrain, x) -> np.ndarray:
    """NumPy twin of :func:`height`, for plotting and host-side checks."""
    e, h, s = (np.asarray(a) for a in terrain)
    i = np.searchsorted(e, x, side="right")
    return h[i] + s[i] * (np.asarray(x) - e[np.maximum(i - 1, 0)])
