"""slipjax.results.stats against scipy.stats (the test-only reference)."""

import numpy as np
import pytest
from scipy import stats as sps

from slipjax.results.stats import rankdata, spearman


@pytest.mark.parametrize("seed", range(4))
def test_rankdata_and_spearman_match_scipy(seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 6, 40).astype(float)  # many ties
    b = a * 0.5 + rng.normal(size=40)
    np.testing.assert_allclose(rankdata(a), sps.rankdata(a))
    assert spearman(a, b) == pytest.approx(sps.spearmanr(a, b).statistic, abs=1e-12)
    assert spearman(a, -a) == pytest.approx(-1.0)
    assert spearman(np.exp(b), b) == pytest.approx(1.0)  # invariant under monotone maps


def test_spearman_degenerate():
    assert np.isnan(spearman([1, 1, 1], [1, 2, 3]))
    assert np.isnan(spearman([1, 2], [1, 2]))
    with pytest.raises(ValueError, match="different lengths"):
        spearman([1, 2, 3], [1, 2])
