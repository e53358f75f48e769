"""The grouped networks compute what they claim: agent ids as one-hot inputs, one shared input."""

from __future__ import annotations

import pytest
import torch

from spreadlab.common.nets import GroupedLinear, GroupedMLP


def test_agent_ids_are_a_one_hot_input():
    torch.manual_seed(0)
    layer = GroupedLinear(1, 4, 6, agent_ids=3)
    x = torch.randn(5, 3, 4)
    # The same layer written out: append one-hot(i) and multiply by [W; W_id].
    one_hot = torch.eye(3).expand(5, 3, 3)
    weight = torch.cat((layer.weight[0], layer.agent_bias), dim=0)
    expected = torch.cat((x, one_hot), dim=-1) @ weight + layer.bias[0]
    torch.testing.assert_close(layer(x), expected)


def test_agent_ids_start_as_rows_of_one_orthogonal_matrix():
    torch.manual_seed(0)
    layer = GroupedLinear(1, 4, 7, gain=1.0, agent_ids=3)
    full = torch.cat((layer.weight[0], layer.agent_bias), dim=0)  # [7, 7]
    torch.testing.assert_close(full.T @ full, torch.eye(7), atol=1e-5, rtol=0)


@pytest.mark.parametrize(("groups", "ids"), [(1, 3), (3, 0)])
def test_one_input_for_all_agents_equals_the_same_input_given_to_each(groups, ids):
    torch.manual_seed(0)
    net = GroupedMLP(groups, 8, 2, hidden=16, layers=2, agent_ids=ids)
    state = torch.randn(5, 8)
    torch.testing.assert_close(net(state), net(state.unsqueeze(1).expand(5, 3, 8)))
    assert net(state).shape == (5, 3, 2)


def test_independent_groups_do_not_share_weights():
    torch.manual_seed(0)
    net = GroupedMLP(3, 4, 2, hidden=8, layers=1)
    x = torch.randn(5, 3, 4)
    out = net(x)
    net.net[0].weight.data[1] += 1.0  # agent 1's first layer only
    changed = net(x)
    torch.testing.assert_close(changed[:, [0, 2]], out[:, [0, 2]])
    assert not torch.allclose(changed[:, 1], out[:, 1])
