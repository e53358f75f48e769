"""The grouped networks compute what they claim: agent ids as one-hot inputs, one shared input."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from torch import nn

from spreadlab.common.nets import (
    EntityOrder,
    GroupedLinear,
    GroupedMLP,
    RunningNorm,
    agent_groups,
    all_finite,
    clip_grad_norm,
    column_major,
    entity_order,
    float64_moments,
    nearest_first,
    state_like_parameters,
    tanh,
)
from spreadlab.envs.spread import SpreadConfig, SpreadEnv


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


@pytest.mark.parametrize(
    ("groups", "ids", "shape"),
    [(1, 0, (5, 3, 4)), (1, 3, (5, 3, 4)), (3, 0, (5, 3, 4)), (2, 0, (5, 4))],
)
def test_a_layer_is_its_product_plus_its_biases_with_the_bias_inside_the_product(
    groups, ids, shape
):
    """Written out: x[b, i] @ W[g(i)] + c[g(i)] (+ e[i]), for a shared layer (the bias added in
    the product), one with ids, independent groups and one input for all groups."""
    torch.manual_seed(0)
    layer = GroupedLinear(groups, 4, 6, agent_ids=ids)
    with torch.no_grad():  # nonzero biases (they start at zero)
        layer.bias.normal_()
    x = torch.randn(*shape)
    if x.dim() == 2:
        expected = torch.stack([x @ layer.weight[g] + layer.bias[g, 0] for g in range(groups)], 1)
    else:
        expected = torch.stack(
            [x[:, i] @ layer.weight[i % groups] + layer.bias[i % groups, 0] for i in range(3)], 1
        )
    if ids:
        expected = expected + layer.agent_bias
    torch.testing.assert_close(layer(x), expected)
    strided = x.transpose(0, -1).contiguous().transpose(0, -1)  # the same values, not contiguous
    assert not strided.is_contiguous()
    torch.testing.assert_close(layer(strided), expected)


def test_shared_weights_are_one_group_with_ids_and_independent_ones_a_group_per_agent():
    assert agent_groups(3, share_parameters=True, agent_ids=True) == (1, 3)
    assert agent_groups(3, share_parameters=True, agent_ids=False) == (1, 0)
    # One network per agent already knows its agent: no id, whatever agent_ids says.
    assert agent_groups(3, share_parameters=False, agent_ids=True) == (3, 0)
    assert agent_groups(3, share_parameters=False, agent_ids=False) == (3, 0)


def test_gradient_clipping_returns_the_norm_before_clipping_and_none_never_clips():
    weight = torch.nn.Parameter(torch.zeros(2))
    weight.grad = torch.tensor([3.0, 4.0])
    assert clip_grad_norm([weight], None).item() == pytest.approx(5.0)
    assert weight.grad.tolist() == [3.0, 4.0]
    assert clip_grad_norm([weight], 1.0).item() == pytest.approx(5.0)
    assert weight.grad.norm().item() == pytest.approx(1.0, rel=1e-5)


def test_no_limit_leaves_every_gradient_as_it_is_even_an_infinite_one():
    weight, bias, unused = (torch.nn.Parameter(torch.zeros(2)) for _ in range(3))
    weight.grad = torch.tensor([3.0, 4.0])
    bias.grad = torch.tensor([math.inf, 1.0])
    norm = clip_grad_norm((p for p in (weight, bias, unused)), None)  # as .parameters()
    assert math.isinf(norm.item())
    # Not scaled: an infinite limit would have multiplied each by inf / inf = NaN.
    assert weight.grad.tolist() == [3.0, 4.0] and bias.grad.tolist() == [math.inf, 1.0]
    assert clip_grad_norm([unused], None).item() == 0.0


def test_all_finite_finds_one_bad_value_in_any_tensor():
    good = [torch.zeros(3), torch.ones(2, 2)]
    assert all_finite(good) and all_finite([])
    for bad in (math.nan, math.inf, -math.inf):
        assert not all_finite([*good, torch.tensor([0.0, bad])])


def test_independent_groups_do_not_share_weights():
    torch.manual_seed(0)
    net = GroupedMLP(3, 4, 2, hidden=8, layers=1)
    x = torch.randn(5, 3, 4)
    out = net(x)
    net.net[0].weight.data[1] += 1.0  # agent 1's first layer only
    changed = net(x)
    torch.testing.assert_close(changed[:, [0, 2]], out[:, [0, 2]])
    assert not torch.allclose(changed[:, 1], out[:, 1])


@pytest.mark.parametrize(("n_agents", "n_landmarks"), [(3, None), (5, 7), (4, 1)])
def test_entity_order_is_mpe2s_nearest_first_order_of_the_same_observation(n_agents, n_landmarks):
    full = SpreadConfig(n_agents=n_agents, n_landmarks=n_landmarks)
    # mpe2's k-nearest view with k = every landmark and every other agent: sorted by the env.
    everything = SpreadConfig(n_agents=n_agents, n_landmarks=n_landmarks,
                              num_landmark_neighbors=full.num_landmarks,
                              num_agent_neighbors=n_agents - 1)  # fmt: skip
    env = SpreadEnv(full, num_envs=64, seed=1, dtype="float64")
    sorted_env = SpreadEnv(everything, num_envs=64, dtype="float64")
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        obs, *_ = env.step(torch.randint(0, 5, (64, n_agents), generator=g))
        expected = sorted_env.set_state(*env.state)
        assert torch.equal(EntityOrder(full)(obs), expected)
    # A view the env already sorts is left alone; with nothing to sort there is no order at all.
    assert entity_order(everything, True) is None and entity_order(full, False) is None


def test_entity_order_moves_whole_slots():
    cfg = SpreadConfig(n_agents=3)  # D = 4 + 2*3 + 2*2 + 2*2 = 18
    obs = torch.zeros(1, 1, 18)
    obs[0, 0, :4] = torch.tensor([9.0, 8.0, 7.0, 6.0])
    obs[0, 0, 4:10] = torch.tensor([3.0, 0.0, 0.0, 1.0, -2.0, 0.0])  # distances 3, 1, 2
    obs[0, 0, 10:14] = torch.tensor([0.0, -5.0, 0.5, 0.5])  # distances 5, 0.71
    out = EntityOrder(cfg)(obs)[0, 0]
    assert out[:4].tolist() == [9.0, 8.0, 7.0, 6.0]
    assert out[4:10].tolist() == [0.0, 1.0, -2.0, 0.0, 3.0, 0.0]
    assert out[10:14].tolist() == [0.5, 0.5, 0.0, -5.0] and out[14:].abs().sum() == 0


def test_entity_order_moves_each_landmarks_velocity_with_it():
    """The full view sorted nearest first is the env's own L-nearest view, velocities included."""
    moving = {"landmark_speed": 0.5, "observe_landmark_velocity": True}
    full = SpreadConfig(n_agents=4, **moving)
    everything = SpreadConfig(n_agents=4, num_landmark_neighbors=4, num_agent_neighbors=3,
                              **moving)  # fmt: skip
    env = SpreadEnv(full, num_envs=32, seed=2, dtype="float64")
    sorted_env = SpreadEnv(everything, num_envs=32, dtype="float64")
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        obs, *_ = env.step(torch.randint(0, 5, (32, 4), generator=g))
        expected = sorted_env.set_state(*env.state)
        assert torch.equal(EntityOrder(full)(obs), expected)


@pytest.mark.parametrize(("groups", "ids", "shape"), [(1, 3, (5, 3, 4)), (3, 0, (5, 3, 4)),
                                                      (2, 0, (5, 4))])  # fmt: skip
def test_column_major_keeps_the_values_and_the_function(groups, ids, shape):
    """The weights laid out [out, in] in memory: the same values and shapes, the same outputs
    and gradients to float rounding, and the gradients laid out as the weights."""
    torch.manual_seed(0)
    rows = GroupedMLP(groups, 4, 5, hidden=16, layers=2, agent_ids=ids)
    cols = copy.deepcopy(rows)
    assert column_major(cols) is cols
    for a, b in zip(rows.parameters(), cols.parameters(), strict=True):
        assert torch.equal(a, b)
    weights = [m.weight for m in cols.modules() if isinstance(m, GroupedLinear)]
    assert all(w.transpose(1, 2).is_contiguous() and not w.is_contiguous() for w in weights)
    x = torch.randn(*shape)
    torch.testing.assert_close(cols(x), rows(x))
    rows(x).square().sum().backward()
    cols(x).square().sum().backward()
    for a, b in zip(rows.parameters(), cols.parameters(), strict=True):
        assert a.grad is not None and b.grad is not None
        torch.testing.assert_close(b.grad, a.grad)
        assert b.grad.stride() == b.stride()


def test_optimizer_state_is_laid_out_as_its_parameters_after_a_load():
    """A row-major checkpoint's Adam state loaded for column-major weights: fused Adam would
    mix up its elements; laid out as the parameters, the step is the row-major one."""
    torch.manual_seed(0)
    value, grad = torch.randn(64, 5), torch.randn(64, 5)
    rows = nn.Parameter(value.clone())
    cols = nn.Parameter(value.t().contiguous().t())
    saved = torch.optim.Adam([rows], lr=0.1, fused=True)
    rows.grad = grad.clone()
    saved.step()
    with torch.no_grad():
        cols.copy_(rows)
    loaded = torch.optim.Adam([cols], lr=0.1, fused=True)
    loaded.load_state_dict(copy.deepcopy(saved.state_dict()))  # as from a checkpoint
    assert loaded.state[cols]["exp_avg"].stride() != cols.stride()  # as the checkpoint had it
    state_like_parameters(loaded)
    assert all(loaded.state[cols][k].stride() == cols.stride() for k in ("exp_avg", "exp_avg_sq"))
    rows.grad, cols.grad = grad.clone(), grad.t().contiguous().t()
    saved.step()
    loaded.step()
    torch.testing.assert_close(cols, rows)


@pytest.mark.parametrize("laid_out", [False, True], ids=["row-major", "column-major"])
@pytest.mark.parametrize(
    ("groups", "ids", "shape"),
    [(1, 3, (64, 3, 5)), (3, 0, (64, 3, 5)), (3, 0, (64, 5)), (1, 0, (64, 5))],
    ids=["shared with ids", "per agent", "one input, per agent", "one input, shared"],
)
def test_a_compiled_layer_has_the_eager_layers_values_and_gradients(groups, ids, shape, laid_out):
    """In either weight layout (IPPO trains column-major ones)."""
    torch.manual_seed(0)
    layer = GroupedLinear(groups, 5, 4, agent_ids=ids)
    if laid_out:
        column_major(layer)
    nn.init.normal_(layer.bias)  # zeros at init: a misplaced bias would go unseen
    x = torch.randn(shape)
    head = torch.randn(shape[0], 3 if groups > 1 or ids else 1, 4)

    def loss(x: torch.Tensor) -> torch.Tensor:
        return (torch.tanh(layer(x)) * head).sum()

    compiled = torch.compile(loss, dynamic=False)
    torch.testing.assert_close(compiled(x), loss(x))
    for param in layer.parameters():
        (mine,) = torch.autograd.grad(loss(x), param)
        (theirs,) = torch.autograd.grad(compiled(x), param)
        torch.testing.assert_close(theirs, mine)


def test_nearest_first_orders_by_distance_and_keeps_ties_in_listed_order():
    xy = torch.tensor([[[3.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -2.0], [0.5, 0.0]]])
    # Distances 3, 1, 1, 2, 0.5: the two at 1 stay as listed (slot 1 before slot 2).
    expected = xy[:, [4, 1, 2, 3, 0]]
    assert torch.equal(nearest_first(xy), expected)
    assert torch.equal(torch.compile(nearest_first, dynamic=False)(xy), expected)


def test_float32_moments_are_the_float64_statistics_to_float32_rounding():
    torch.manual_seed(0)
    exact, fast = RunningNorm(3), RunningNorm(3, float32_moments=True)
    for scale in (1.0, 100.0):  # two batches merged
        batch = torch.randn(2000, 7, 3) * scale + torch.tensor([5.0, -3.0, 1e3])
        exact.update(batch)
        fast.update(batch)
    assert fast.count == exact.count
    torch.testing.assert_close(fast.mean, exact.mean, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(fast.var, exact.var, rtol=1e-6, atol=0)
    assert fast.mean.dtype == fast.var.dtype == torch.float64


def test_compiled_float64_moments_are_the_float64_statistics():
    """Compiled, the float64 conversion is fused into the reduction: still float64's figures."""
    torch.manual_seed(0)
    x = torch.randn(5000, 7) * 3 + 1
    mean, var = torch.compile(float64_moments, dynamic=False)(x)
    assert mean.dtype == var.dtype == torch.float64
    exact = x.double()
    torch.testing.assert_close(mean, exact.mean(0), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(var, exact.var(0, unbiased=False), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_networks_tanh_is_tanh_and_so_is_its_gradient(compiled):
    """Eager, compiled and under torch.func.grad: tanh's values and gradient to float rounding,
    finite where the sigmoid saturates."""
    layer = torch.compile(tanh) if compiled else tanh
    x = torch.linspace(-60, 60, 2001, requires_grad=True)
    y = layer(x)
    torch.testing.assert_close(y, torch.tanh(x), atol=4e-7, rtol=0)
    (grad,) = torch.autograd.grad(y.sum(), x)
    torch.testing.assert_close(grad, 1 - torch.tanh(x).detach() ** 2, atol=1e-6, rtol=0)
    assert torch.isfinite(grad).all()  # no overflow at |x| = 60
    by_func = torch.func.grad(lambda v: layer(v).sum())(x.detach())
    torch.testing.assert_close(by_func, grad, atol=1e-7, rtol=0)
