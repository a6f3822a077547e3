"""Running a notebook top to bottom in quick mode (shared by the notebook test files,
which are split so that xdist's per-file scheduling puts the long runs on both workers)."""

import json
import os
import pathlib

import pytest

NOTEBOOK_DIR = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EARLY = [p for p in NOTEBOOKS if p.name < "03"]  # run by test_notebooks.py
LATE = [p for p in NOTEBOOKS if "03" <= p.name < "05"]  # run by test_notebooks_late.py
LATEST = [p for p in NOTEBOOKS if p.name >= "05"]  # run by test_notebooks_latest.py


MARK = "SLIPJAX-CLAIMS "


def run_quick(path, tmp_path, monkeypatch, probe: str | None = None) -> dict:
    """Execute the notebook at ``path`` with SLIPJAX_QUICK=1 in ``tmp_path``; assert that no
    cell raised and that it wrote its figures there.

    ``probe``: code run after the last cell, in the same kernel (nothing is computed
    again: it reads the notebook's own variables), that leaves a dict ``claims`` of the
    numbers the notebook's text states; returned as plain values (JSON)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("SLIPJAX_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # the kernel is a process of its own: it runs as a user's does, slipjax.setup() with
    # the sweeps' XLA options (which the test process itself leaves off, tests/conftest.py),
    # on one device, since the session's two workers already share the two cores (with
    # two devices per kernel the four notebooks took 255 s, against 195 s so and 235 s at XLA's
    # defaults without slipjax.setup())
    monkeypatch.setenv("SLIPJAX_SWEEP_FLAGS", "1")
    monkeypatch.setenv("SLIPJAX_DEVICES", "1")
    # and with the library's own rule for small batches (one configuration per call up to
    # edge.ONE_SAMPLE_MAX), which the test process turns off (tests/conftest.py):
    # notebook 02 took 32 s so against 41 s in 128-lane calls
    monkeypatch.delenv("SLIPJAX_ONE_SAMPLE_MAX", raising=False)
    nb = nbformat.read(path, as_version=4)
    # the notebook's own slipjax.setup() turns on the session's compilation cache
    # (SLIPJAX_CACHE_DIR, tests/conftest.py): programs the tests or another notebook
    # compiled are loaded, not compiled again
    if probe is not None:
        nb.cells.append(nbformat.v4.new_code_cell(
            probe + f"\nimport json as _json\nprint({MARK!r} + _json.dumps({{k: float(v) for k, v in claims.items()}}))"))
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    assert os.listdir(tmp_path)  # it wrote its figures where it ran
    if probe is None:
        return {}
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.output_type == "stream")
    line = next(ln for ln in text.splitlines() if ln.startswith(MARK))
    return json.loads(line[len(MARK):])


# ---------------------------------------------------------------- the numbers the text states
# For each notebook: a probe (run in its kernel after the last cell; reads its variables)
# and the checks of what its markdown says, with the tolerance the text implies.

PROBE_01 = """
claims = {}
sc, r = hop["hop"]
claims["hop_apex2"] = r.apex_y[2]
sc, r = hop["hop-open"]
n = int((r.reached == 4).sum())
claims["hop_open_decays"] = bool(np.all(np.diff(r.apex_y[:n + 1]) < 0))
sc = scenarios.get("flat", STRIDES, strategy="ric")
r = run(sc.params, sc.terrain, CFG)
eh, _ = errors(r, sc.params)
n = int((r.reached == 4).sum())
claims["ric_final_eh"] = eh[n]
claims["ric_spring_at_bottom"] = float(np.max(sc.params.k * (sc.params.r0 - r.bottom_r[:n])))
"""


def check_01(c):
    # "With HFC the apex returns to 0.84 m within two cycles"
    assert abs(c["hop_apex2"] - 0.84) < 0.005, c
    # "without it the apex decays every cycle"
    assert c["hop_open_decays"] == 1.0, c
    # "RIC settles about 5 % high ... the spring (about 1 kN at bottom)"
    assert 0.04 <= c["ric_final_eh"] <= 0.06, c
    assert 700.0 <= c["ric_spring_at_bottom"] <= 1300.0, c


PROBE_03 = """
claims = {}
for i, name in enumerate(prob.names):
    claims[f"fwd_rev_{name}"] = abs(gf[i] - gr[i]) / abs(gr[i])
    claims[f"fwd_fd_{name}"] = abs(gf[i] - fd[i]) / abs(fd[i])
    claims[f"snapped_fd_{name}"] = abs(gs[i] - fd[i]) / abs(fd[i])
claims["train_initial"] = res.train_loss_initial
claims["train_final"] = res.train_loss_final
"""


def check_03(c):
    for name in ("mu", "k"):
        # "forward = reverse = finite differences"
        assert c[f"fwd_rev_{name}"] < 1e-8, c
        assert c[f"fwd_fd_{name}"] < 1e-4, c
        # snapped: "disagrees with the finite differences ... by far more than the located
        # gradient does"
        assert c[f"snapped_fd_{name}"] > 100 * c[f"fwd_fd_{name}"], c
    # tuning "from a poor start mu = 0.02 s": the training objective goes down
    assert c["train_final"] < c["train_initial"], c


PROBE_04 = """
claims = {}
claims["nonfailing_all_viable"] = bool(np.array_equal(np.asarray(k.Q_V), ~np.asarray(k.Q_F)))
i35 = int(np.argmin(np.abs(s_grid - 0.35)))
claims["measure_at_035"] = float(np.asarray(k.S_M)[i35])
claims["down_max_over_r0"] = float(np.max(st.down[ok])) / float(paper.r0)
claims["paper_stable"] = bool(st0.steady[0] and g0.exists[0])
claims["cells_deeper_down"] = float(np.mean(st.down[ok] > st0.down[0]))
claims["spearman_norm_down"] = spearman(gs.norm[ok], st.down[ok])
claims["mfpt_ratio"] = res.mfpt / mc.mfpt
"""


def check_04(c):
    # "Every non-failing pair of this grid is viable"
    assert c["nonfailing_all_viable"] == 1.0, c
    # "near s = 0.35 about a quarter of the angles work"
    assert 0.15 <= c["measure_at_035"] <= 0.35, c
    # "(up to the search's bound of 2 r0)"
    assert c["down_max_over_r0"] <= 2.0 + 1e-3, c
    # "The paper's gains sit in the stable region but not at its most robust"
    assert c["paper_stable"] == 1.0 and c["cells_deeper_down"] > 0, c
    # "stiffer legs with larger mu take deeper steps down ... and have a smaller gait
    # sensitivity norm": the norm falls as the step down grows
    assert c["spearman_norm_down"] < 0, c
    # the chain's "MFPT is within a few per cent of the simulated one here"
    assert abs(c["mfpt_ratio"] - 1.0) < 0.1, c


PROBE_05 = """
claims = {}
claims["policy_over_constants"] = r.result.mfpt / float(np.max(r.constant))
claims["policy_chain_over_mc"] = r.result.mfpt / mc_policy.mfpt
claims["policy_failures"] = mc_policy.failures
claims["slow_mu_below_fast_mu"] = bool(
    np.mean(ACTIONS[r.action[(r.nodes[:, 1] < r.nodes[0, 1]) & np.isfinite(r.result.m)]])
    < np.mean(ACTIONS[r.action[(r.nodes[:, 1] > r.nodes[0, 1]) & np.isfinite(r.result.m)]]))
"""


def check_05(c):
    # "On the same mesh the policy's chain outlasts holding any one of its values"
    assert c["policy_over_constants"] >= 1.0 - 1e-9, c
    # "Monte Carlo of the policy itself agrees with its chain within 25 %"
    assert c["policy_failures"] > 100 and abs(c["policy_chain_over_mc"] - 1.0) < 0.25, c
    # "a low mu when the runner is slow, a high one when it is fast"
    assert c["slow_mu_below_fast_mu"] == 1.0, c


CLAIMS = {"01_reproduce_paper.ipynb": (PROBE_01, check_01), "03_gradient_tuning.ipynb": (PROBE_03, check_03),
          "04_robustness.ipynb": (PROBE_04, check_04), "05_mfpt_policy.ipynb": (PROBE_05, check_05)}
"""What each notebook's text states, by notebook: ``(probe, check)`` (02 states no number
it computes: its text defines the quantities its cells print)."""


def run_and_check(path, tmp_path, monkeypatch):
    """:func:`run_quick`, then the checks of the numbers the notebook's text states
    (:data:`CLAIMS`), on the values its executed cells computed."""
    probe, check = CLAIMS.get(path.name, (None, None))
    claims = run_quick(path, tmp_path, monkeypatch, probe)
    if check is not None:
        check(claims)
