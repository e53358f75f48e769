"""Across-seed statistics against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spreadlab.analysis.aggregate import band, iqm, moving_average, summarize


def test_summary_of_five_seeds():
    stats = summarize([0.5, 0.8, 0.82, 0.84, 0.85])
    assert stats.mean == pytest.approx(0.762)
    assert stats.std == pytest.approx(np.std([0.5, 0.8, 0.82, 0.84, 0.85], ddof=1))
    # 25% trimmed from each end of 5 values drops one each side: mean of 0.8, 0.82, 0.84.
    assert stats.iqm == pytest.approx(0.82)
    assert stats.ci_low <= stats.iqm <= stats.ci_high
    assert stats.ci_low >= 0.5 and stats.ci_high <= 0.85
    assert stats.n == 5
    assert summarize([0.5, 0.8, 0.82, 0.84, 0.85]) == stats  # seeded bootstrap: reproducible


def test_iqm_ignores_one_outlying_seed_where_the_mean_does_not():
    values = np.array([0.80, 0.81, 0.82, 0.83, 0.84, 0.85, 0.86, 0.0])
    assert iqm(values) == pytest.approx(np.mean([0.81, 0.82, 0.83, 0.84]))
    assert np.mean(values) < 0.75


def test_degenerate_inputs():
    one = summarize([0.7])
    assert (one.mean, one.std, one.iqm, one.ci_low, one.ci_high) == (0.7, 0.0, 0.7, 0.7, 0.7)
    none = summarize([math.nan])
    assert none.n == 0 and math.isnan(none.mean)
    assert none.mean_std() == "n/a"
    same = summarize([0.5, 0.5, 0.5])
    assert same.ci_low == same.ci_high == 0.5


def test_moving_average_is_trailing_and_skips_nans():
    x = np.array([1.0, 2.0, 3.0, np.nan, 5.0, 6.0])
    np.testing.assert_allclose(moving_average(x, 2), [1.0, 1.5, 2.5, 3.0, 5.0, 5.5])
    np.testing.assert_allclose(moving_average(x, 1)[[0, 4]], [1.0, 5.0])
    with pytest.raises(ValueError, match="window"):
        moving_average(x, 0)


def test_band_interpolates_seeds_onto_the_steps_all_of_them_cover():
    a = (np.array([0.0, 10.0]), np.array([0.0, 10.0]))
    b = (np.array([0.0, 5.0, 8.0]), np.array([2.0, 7.0, 10.0]))
    x, mean, low, high = band([a, b])
    assert x[0] == 0.0 and x[-1] == 8.0  # the shorter run ends the grid
    # At step 5: a = 5, b = 7 -> mean 6, std (ddof 1) sqrt(2).
    at5 = np.interp(5.0, x, mean)
    assert at5 == pytest.approx(6.0, abs=1e-9)
    np.testing.assert_allclose(high - mean, mean - low)
    assert np.interp(5.0, x, high - mean) == pytest.approx(math.sqrt(2), rel=1e-6)


def test_probability_of_improvement_counts_every_pair_and_ties_as_half():
    from spreadlab.analysis.aggregate import probability_of_improvement

    # 0.8 and 0.85 beat all three; 0.1 ties 0.1 (a half) and loses to 0.2 and 0.3: 6.5 / 9.
    found = probability_of_improvement([0.8, 0.85, 0.1], [0.1, 0.2, 0.3])
    assert found["p"] == pytest.approx(6.5 / 9)
    assert 0.0 <= found["ci_low"] <= found["p"] <= found["ci_high"] <= 1.0
    assert probability_of_improvement([0.9, 0.8], [0.1, 0.2]) == {
        "p": 1.0, "ci_low": 1.0, "ci_high": 1.0, "n_x": 2, "n_y": 2}  # fmt: skip
    assert probability_of_improvement([0.5, 0.5], [0.5])["p"] == 0.5
    one = probability_of_improvement([0.9], [0.1, 0.2, 0.95])  # one seed: no interval
    assert one["p"] == pytest.approx(2 / 3) and math.isnan(one["ci_low"])
    none = probability_of_improvement([math.nan], [0.1])
    assert math.isnan(none["p"]) and none["n_x"] == 0
