"""GAE and discounted returns against values worked out by hand, truncation included."""

from __future__ import annotations

import pytest
import torch

from spreadlab.common.returns import discounted_returns, gae


def column(*values):
    return torch.tensor(values, dtype=torch.float64).unsqueeze(1)  # [T, 1]


def test_gae_bootstraps_through_truncation_and_stops_at_the_boundary():
    # Two episodes of two steps; each ends by truncation (not termination).
    r = column(1.0, 2.0, 3.0, 4.0)
    v = column(0.5, 0.25, 1.0, 2.0)
    # V of the next state: step 0 -> V(s1) = 0.25; step 1 ended: V(final obs) = 10;
    # step 2 -> V(s3) = 2.0; step 3 ended: V(final obs) = 20.
    nv = column(0.25, 10.0, 2.0, 20.0)
    term = torch.zeros(4, 1, dtype=torch.bool)
    end = torch.tensor([[False], [True], [False], [True]])
    g, lam = 0.9, 0.5
    adv, ret = gae(r, v, nv, term, end, g, lam)
    d1 = 2.0 + g * 10.0 - 0.25  # 10.75
    d0 = 1.0 + g * 0.25 - 0.5  # 0.725
    d3 = 4.0 + g * 20.0 - 2.0  # 20.0
    d2 = 3.0 + g * 2.0 - 1.0  # 3.8
    expected = [d0 + g * lam * d1, d1, d2 + g * lam * d3, d3]
    assert adv[:, 0].tolist() == pytest.approx(expected)
    values = v[:, 0].tolist()
    assert ret[:, 0].tolist() == pytest.approx(
        [a + b for a, b in zip(expected, values, strict=True)]
    )


def test_termination_zeroes_the_bootstrap():
    adv, _ = gae(
        column(1.0),
        column(0.5),
        column(100.0),
        torch.tensor([[True]]),
        torch.tensor([[True]]),
        0.99,
        0.95,
    )
    assert adv.item() == pytest.approx(0.5)  # 1 - 0.5, the 100 is ignored


def test_gae_with_lambda_one_is_the_bootstrapped_return_minus_value():
    r = column(1.0, 1.0, 1.0)
    v = column(0.0, 0.0, 0.0)
    nv = column(0.0, 0.0, 5.0)
    none = torch.zeros(3, 1, dtype=torch.bool)
    end = torch.tensor([[False], [False], [True]])
    adv, _ = gae(r, v, nv, none, end, 0.5, 1.0)
    ret = discounted_returns(r, nv, none, end, 0.5)
    # G2 = 1 + 0.5 * 5 = 3.5; G1 = 1 + 0.5 * 3.5 = 2.75; G0 = 1 + 0.5 * 2.75 = 2.375
    assert ret[:, 0].tolist() == pytest.approx([2.375, 2.75, 3.5])
    torch.testing.assert_close(adv, ret)


def test_plain_monte_carlo_returns_without_bootstrap():
    r = column(1.0, 2.0, 3.0)
    end = torch.tensor([[False], [True], [True]])
    none = torch.zeros(3, 1, dtype=torch.bool)
    ret = discounted_returns(r, torch.zeros(3, 1, dtype=torch.float64), none, end, 0.9)
    assert ret[:, 0].tolist() == pytest.approx([1 + 0.9 * 2, 2.0, 3.0])


def test_returns_bootstrap_where_the_rollout_stops_mid_episode():
    # Two steps, no episode end: G1 = -1 + 0.99 * (-10); G0 = -1 + 0.99 * G1 — as GAE(lambda=1).
    r = column(-1.0, -1.0)
    nv = column(-10.0, -10.0)
    none = torch.zeros(2, 1, dtype=torch.bool)
    ret = discounted_returns(r, nv, none, none, 0.99)
    g1 = -1 + 0.99 * -10
    assert ret[:, 0].tolist() == pytest.approx([-1 + 0.99 * g1, g1])
    # GAE(lambda=1) returns agree when the values are consistent (V(s1) = next_values[0]).
    _, gae_returns = gae(r, column(0.0, -10.0), nv, none, none, 0.99, 1.0)
    torch.testing.assert_close(gae_returns, ret)
