"""``plot.stability_map``: the drawn axes, marks, facets, legend and reduction (artists, not
pixels), on small hand-made datasets; and the trajectory rebuilt from the recorded stance."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr

from slipjax import Params, SimConfig, plot, run, terrain

MU = [0.0, 0.1, 0.2, 0.3]
K = [2000.0, 6000.0, 10000.0]
REASONS = np.array([["bounce_back", "ok", "ok"],
                    ["stubbed", "ok", "ok"],
                    ["fall", "ok", "ok"],
                    ["fall", "ok", "ok"]])  # (mu, k)


def dataset(extra: dict | None = None, seed_flip: bool = False, **attrs) -> xr.Dataset:
    """A sweep-like result over mu x k (x the ``extra`` dims), as run_sweep writes it."""
    extra = extra or {}
    shape = (len(MU), len(K)) + tuple(len(v) for v in extra.values())
    reason = np.broadcast_to(REASONS.reshape(REASONS.shape + (1,) * len(extra)), shape).copy()
    if seed_flip:  # the last seed (last extra dim) fails at (mu=0.1, k=6000)
        reason[1, 1, ..., -1] = "no_apex"
    surv = reason == "ok"
    conv = surv.copy()
    conv[0] = False  # mu = 0: survives without converging
    stc = np.where(conv, 3 + np.arange(shape[0]).reshape((-1,) + (1,) * (len(shape) - 1)), -1)
    err = np.where(surv, 0.004, np.nan)
    err = np.where(surv & ~conv, 0.05, err)
    dims = ["mu", "k", *extra]
    data = {name: (dims, arr) for name, arr in dict(
        survived=surv, converged=conv, fail_reason=reason.astype(str), strides_to_converge=stc,
        final_err_h=err, final_err_v=-0.5 * err, fail_stride=np.where(surv, 0, 2)).items()}
    coords = {"mu": MU, "k": K, **extra}
    base = dict(title="slipjax sweep", n_strides=8, tol=0.01, tol_last=5, terrain="flat",
                amplitude=0.02)
    base.update({f"param_{k}": v for k, v in Params._field_defaults.items()})
    base.update(attrs)
    return xr.Dataset(data, coords=coords, attrs=base)


def heatmaps(fig, panel=None):
    axes = [a for a in fig.axes if a.get_label().startswith("stability_map:")]
    return [a for a in axes if panel is None or a.get_label().split(":")[1] == panel]


def stars(ax):
    return [ln for ln in ax.lines if ln.get_marker() == "*"]


def legend_texts(fig):
    return [t.get_text() for lg in fig.legends for t in lg.get_texts()]


def test_axes_labels_marks_and_colorbars():
    fig = plot.stability_map(dataset())
    axes = heatmaps(fig)
    assert [a.get_label().split(":")[1] for a in axes] == ["outcome", "strides", "error"]
    for ax in axes:
        assert "mu" in ax.get_xlabel() and "[s]" in ax.get_xlabel()
        (mark,) = stars(ax)  # the paper's operating point on every panel
        assert list(mark.get_xdata()) == [0.1] and list(mark.get_ydata()) == [6000.0]
    assert "k" in axes[0].get_ylabel() and "[N/m]" in axes[0].get_ylabel()
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    labels = [b.get_xlabel() for b in bars]
    assert len(bars) == 2
    assert any("strides to converge" in s for s in labels)
    assert any("final error" in s and "[%]" in s for s in labels)
    assert any("paper operating point" in t and "mu = 0.1 s" in t and "k = 6000 N/m" in t
               for t in legend_texts(fig))
    assert fig not in [plt.figure(n) for n in plt.get_fignums()]  # not left open in pyplot


def test_one_legend_entry_per_failure_reason():
    texts = legend_texts(plot.stability_map(dataset()))
    for reason in ("fall", "stubbed", "bounce_back"):
        assert sum(t.startswith(f"failed: {reason} (") for t in texts) == 1, texts
    assert not any(t.startswith("failed: collapse") for t in texts)
    assert any(t.startswith("converged (") for t in texts)
    assert any(t.startswith("survived, not converged (") for t in texts)
    assert "failed: fall (2)" in texts  # with its count of configurations
    # outcome colours are distinct per reason
    colors = {plot.OUTCOME_COLORS[o] for o in plot.OUTCOMES}
    assert len(colors) == len(plot.OUTCOMES)


def test_outcome_panel_values():
    fig = plot.stability_map(dataset())
    (ax,) = heatmaps(fig, "outcome")
    codes = np.asarray(ax.collections[0].get_array()).reshape(len(K), len(MU))  # (k, mu)
    expect = np.vectorize(lambda r: plot.OUTCOMES.index(r) if r != "ok" else 0)(REASONS.T)
    expect[1:, 0] = plot.OUTCOMES.index("survived")  # mu = 0 survives but does not converge
    assert np.array_equal(codes, expect)


def test_facets_over_a_categorical_dimension():
    ds = dataset({"strategy": ["vsc", "cfc", "none"]})
    fig = plot.stability_map(ds)  # facet picked: strategy
    rows = heatmaps(fig, "outcome")
    assert [a.get_label() for a in rows] == [f"stability_map:outcome:strategy={s}"
                                             for s in ("vsc", "cfc", "none")]
    assert all("strategy = " in a.get_ylabel() for a in rows)
    assert len(heatmaps(fig)) == 3 * 3 and not heatmaps(fig, "survived")
    for ax in heatmaps(fig):
        assert len(stars(ax)) == 1
    fig = plot.stability_map(ds, facet=False)  # no facets: strategy is reduced
    assert len(heatmaps(fig, "outcome")) == 1 and len(heatmaps(fig, "survived")) == 1


def test_extra_dims_reduced_by_the_documented_rule():
    ds = dataset({"terrain": ["flat", "rough"], "seed": [0, 1, 2, 3]}, seed_flip=True)
    fig = plot.stability_map(ds, facet="terrain")
    assert len(heatmaps(fig, "outcome")) == 2
    for t in ("flat", "rough"):
        (ax,) = [a for a in heatmaps(fig, "survived") if a.get_label().endswith(f"terrain={t}")]
        got = np.asarray(ax.collections[0].get_array()).reshape(len(K), len(MU))
        want = ds.survived.sel(terrain=t).mean("seed").transpose("k", "mu").values
        np.testing.assert_allclose(got, want)
        assert got[1, 1] == 0.75  # 3 of 4 seeds survive at (mu=0.1, k=6000)
        (ax,) = [a for a in heatmaps(fig, "outcome") if a.get_label().endswith(f"terrain={t}")]
        codes = np.asarray(ax.collections[0].get_array()).reshape(len(K), len(MU))
        assert codes[1, 1] == plot.OUTCOMES.index("converged")  # the most frequent outcome
        (ax,) = [a for a in heatmaps(fig, "error") if a.get_label().endswith(f"terrain={t}")]
        err = np.ma.filled(np.asarray(ax.collections[0].get_array()).reshape(len(K), len(MU)),
                           np.nan)
        assert err[1, 1] == pytest.approx(0.4)  # median over the survivors [%]
    assert any("4 samples over seed" in t.get_text() for t in fig.texts)


def test_facet_on_a_coordinate_of_a_zipped_case():
    case = dict(terrain=("case", ["flat", "sunken", "rough", "rough"]), seed=("case", [0, 0, 0, 1]))
    ds = dataset({"case": np.arange(4)}).assign_coords(**case)
    fig = plot.stability_map(ds)
    rows = [a.get_label().split(":")[2] for a in heatmaps(fig, "outcome")]
    assert rows == ["terrain=flat", "terrain=sunken", "terrain=rough"]
    assert heatmaps(fig, "survived")  # the rough row holds two seeds: fractions drawn


def test_base_point_other_than_the_paper_and_outside_the_grid():
    fig = plot.stability_map(dataset(param_mu=0.2))
    (mark,) = stars(heatmaps(fig)[0])
    assert list(mark.get_xdata()) == [0.2]
    assert any(t.startswith("base point: mu = 0.2 s") for t in legend_texts(fig))
    fig = plot.stability_map(dataset(param_k=50000.0))  # off the grid: not drawn
    assert not any(stars(a) for a in heatmaps(fig))


def test_other_axes_one_dimensional_and_errors(tmp_path):
    ds = dataset()
    path = tmp_path / "m.png"
    fig = plot.stability_map(ds, x="k", y="mu", path=str(path))
    assert path.stat().st_size > 10000
    ax = heatmaps(fig)[0]
    assert "k [N/m]" in ax.get_xlabel() and "mu" in ax.get_ylabel()
    (mark,) = stars(ax)
    assert list(mark.get_xdata()) == [6000.0] and list(mark.get_ydata()) == [0.1]
    fig = plot.stability_map(ds.isel(k=1), x="mu", y=None)
    assert len(heatmaps(fig)) == 3
    assert plot.pick_axes(ds) == ("mu", "k")
    with pytest.raises(ValueError, match="'foo' is not a dimension"):
        plot.stability_map(ds, x="foo")
    with pytest.raises(ValueError, match="no variable 'survived'"):
        plot.stability_map(ds.drop_vars("survived"))
    with pytest.raises(ValueError, match="facet 'nope'"):
        plot.stability_map(ds, facet="nope")


def test_trajectory_uses_the_recorded_stance_states():
    rec = run(Params.paper(), terrain.flat(), SimConfig(n_strides=3, save_stance=200))
    tr = plot.trajectory(rec, Params.paper())
    stance = [p for p in tr.pieces if p["phase"] == "stance"]
    assert len(stance) == 3
    for i, p in enumerate(stance):
        n = int(rec.stance_n[i])
        t = np.asarray(rec.stance_t[i, :n])
        keep = np.concatenate([[True], np.diff(t) > 1e-12])
        np.testing.assert_array_equal(p["t"], t[keep])
        np.testing.assert_array_equal(p["vx"], np.asarray(rec.stance_v[i, :n, 0])[keep])
        assert p["t"][0] == pytest.approx(float(rec.td_t[i]))
        assert p["t"][-1] == pytest.approx(float(rec.lo_t[i]))
    assert not hasattr(plot, "stance_times")


# --- fixed layouts (slipjax.plot.common.inch_grid): margins in inches, nothing cut or overlapping ---

def test_inch_grid_puts_margins_and_gaps_where_asked():
    from matplotlib.gridspec import GridSpec

    size = (9.0, 6.0)
    kw = plot.common.inch_grid(size, 2, 3, left=0.8, right=0.3, bottom=0.5, top=0.7, hgap=0.6, wgap=0.4)
    fig = plt.figure(figsize=size)
    gs = GridSpec(2, 3, figure=fig, height_ratios=[2, 1], **kw)
    boxes = [[fig.add_subplot(gs[i, j]).get_position() for j in range(3)] for i in range(2)]
    inch = lambda v, d: v * size[d]  # noqa: E731
    assert inch(boxes[1][0].x0, 0) == pytest.approx(0.8)
    assert inch(1 - boxes[0][2].x1, 0) == pytest.approx(0.3)
    assert inch(boxes[1][0].y0, 1) == pytest.approx(0.5)
    assert inch(1 - boxes[0][0].y1, 1) == pytest.approx(0.7)
    assert inch(boxes[0][0].y0 - boxes[1][0].y1, 1) == pytest.approx(0.6)
    assert inch(boxes[0][1].x0 - boxes[0][0].x1, 0) == pytest.approx(0.4)
    assert boxes[0][0].height == pytest.approx(2 * boxes[1][0].height)
    plt.close(fig)
    with pytest.raises(ValueError, match="no room"):
        plot.common.inch_grid((2, 2), 2, 1, left=0.5, right=0.5, bottom=0.5, top=0.5, hgap=1.5)


def assert_laid_out(fig):
    """Everything drawn lies inside the canvas, and no two axes (the tick labels, axis
    labels, titles, legends and annotations they draw included) overlap, nor does the
    figure's title or legend any of them."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if not isinstance(fig.canvas, FigureCanvasAgg):  # a Figure made without pyplot
        FigureCanvasAgg(fig)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    w, h = fig.canvas.get_width_height()
    boxes = [(a.get_label() or a.get_title(loc="left"), a.get_tightbbox(r)) for a in fig.axes if a.get_visible()]
    boxes += [(t.get_text(), t.get_window_extent(r)) for t in fig.texts if t.get_text().strip()]
    boxes += [("figure legend", lg.get_window_extent(r)) for lg in fig.legends]
    for name, b in boxes:
        assert b.x0 >= -1 and b.y0 >= -1 and b.x1 <= w + 1 and b.y1 <= h + 1, (name, b, (w, h))
    for i, (a, ba) in enumerate(boxes):
        for b, bb in boxes[i + 1:]:
            assert not ba.padded(-1).overlaps(bb.padded(-1)), (a, b)


@pytest.mark.parametrize("case", ["paper", "failing"])
def test_run_figures_laid_out(case, tmp_path, monkeypatch):
    p = Params.paper() if case == "paper" else Params.paper(mu=0.3, k=3000.0)  # fails in stride 2
    t = terrain.flat()
    rec = run(p, t, SimConfig(n_strides=3, save_stance=200))
    assert (case == "failing") == (int(rec.status) != 0)
    figs = []
    monkeypatch.setattr(plt, "close", figs.append)  # keep the figures the functions write
    plot.paper_figure(rec, p, t, str(tmp_path / "a.png"))
    plot.motion_sequence(rec, p, t, str(tmp_path / "b.png"))
    for fig in figs:
        assert_laid_out(fig)
    monkeypatch.undo()
    for fig in figs:
        plt.close(fig)


@pytest.mark.parametrize("actions", [True, False])
def test_viability_figure_laid_out(actions):
    s = np.linspace(0.1, 0.99, 12)
    a = np.linspace(-0.2, 1.2, 9)
    qv = (s[:, None] > 0.3) & (a[None, :] > 0.2) & (a[None, :] < 0.9)
    dims, coords = (("s", "theta_td"), {"s": s, "theta_td": a}) if actions else (("s",), {"s": s})
    if actions:
        data = dict(Q_F=(dims, ~qv & (a[None, :] > 1.0)), Q_V=(dims, qv), Q_M=(dims, np.where(qv, 0.2, 0.0)),
                    S_V=(("s",), qv.any(1)), S_M=(("s",), qv.mean(1)))
    else:
        data = dict(Q_F=(dims, s < 0.2), S_V=(dims, s > 0.3), S_M=(dims, (s > 0.3) * 1.0),
                    s_next=(dims, 0.5 + 0.5 * s))
    ds = xr.Dataset(data, coords=coords, attrs=dict(state_dims="s", action_dims="theta_td" if actions else "",
                                                    energy=1877.0))
    fig = plot.viability_figure(ds)
    assert_laid_out(fig)
    plt.close(fig)


@pytest.mark.parametrize("case", ["plain", "facets", "reduced", "zipped", "one-d", "categorical-y"])
def test_stability_map_laid_out(case):
    if case == "plain":
        fig = plot.stability_map(dataset())
    elif case == "facets":
        fig = plot.stability_map(dataset({"strategy": ["vsc", "cfc", "none"]}))
    elif case == "reduced":
        fig = plot.stability_map(dataset({"terrain": ["flat", "rough"], "seed": [0, 1, 2, 3]}, seed_flip=True),
                                 facet="terrain")
    elif case == "zipped":
        ds = dataset({"case": np.arange(4)}).assign_coords(
            terrain=("case", ["flat", "sunken", "rough", "rough"]), seed=("case", [0, 0, 0, 1]))
        fig = plot.stability_map(ds)
    elif case == "one-d":
        fig = plot.stability_map(dataset().isel(k=1), x="mu", y=None)
    else:  # a categorical y axis: its names are the tick labels
        fig = plot.stability_map(dataset({"terrain": ["flat", "rough-smooth"]}).isel(k=0), x="mu", y="terrain",
                                 facet=False)
    assert_laid_out(fig)
