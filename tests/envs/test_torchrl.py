"""The TorchRL env: TorchRL's own spec check, and rollouts equal to SpreadEnv's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

pytest.importorskip(
    "torchrl", reason="the torchrl extra is not installed (pip install -e '.[torchrl]')"
)

from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from spreadlab.envs.spread import SpreadConfig, SpreadEnv
from spreadlab.envs.torchrl import SpreadTorchRLEnv


@pytest.mark.parametrize(
    "config",
    [
        SpreadConfig(),
        SpreadConfig(n_agents=1),
        SpreadConfig(n_agents=7, continuous_actions=True),
        SpreadConfig(n_agents=7, num_landmark_neighbors=3, num_agent_neighbors=2),
    ],
    ids=["n3", "n1", "n7-continuous", "n7-k-nearest"],
)
def test_passes_torchrl_s_spec_check(config):
    env = SpreadTorchRLEnv(config, num_envs=4, seed=1)
    check_env_specs(env)
    n, d = config.n_agents, config.obs_dim
    td = env.rollout(3)
    assert td["agents", "observation"].shape == (4, 3, n, d)
    assert td["next", "agents", "reward"].shape == (4, 3, n, 1)
    action_shape = (4, 3, n, 5) if config.continuous_actions else (4, 3, n)
    assert td["agents", "action"].shape == action_shape
    assert set(env.done_keys) == {"done", "terminated", "truncated"}


def _actions(steps: int, envs: int, n: int) -> torch.Tensor:
    return torch.randint(0, 5, (steps, envs, n), generator=torch.Generator().manual_seed(0))


def test_a_rollout_walks_the_episodes_spreadenv_walks():
    """Over two and a half episodes: ``next`` holds each episode's last observation, the step
    after it the next episode's first, as SpreadEnv hands them over for the same seed."""
    steps, envs = 60, 4
    actions = _actions(steps, envs, 3)
    env = SpreadTorchRLEnv(num_envs=envs, seed=3)
    env.set_seed(7)
    at = iter(actions)

    def policy(td: TensorDict) -> TensorDict:
        return td.set(("agents", "action"), next(at))

    td = env.rollout(steps, policy=policy, break_when_any_done=False)
    ref = SpreadEnv(num_envs=envs, seed=3)
    ref.reset(seed=7)
    obs = ref.reset()
    for t in range(steps):
        assert torch.equal(td["agents", "observation"][:, t], obs), t
        obs, reward, terminated, truncated, info = ref.step(actions[t])
        nxt = td["next"][:, t]
        assert torch.equal(nxt["agents", "observation"], info["final_obs"]), t
        assert torch.equal(nxt["agents", "reward"][..., 0], reward), t
        assert torch.equal(nxt["truncated"][:, 0], truncated), t
        assert torch.equal(nxt["terminated"][:, 0], terminated), t
        assert torch.equal(nxt["done"][:, 0], truncated | terminated), t
    assert td["next", "truncated"][:, 24].all() and td["next", "truncated"][:, 49].all()
    assert not td["next", "terminated"].any()


def test_a_collector_gets_the_same_data_as_a_loop_over_spreadenv():
    """Collector's step-and-reset path with a policy of the observation."""
    envs, frames = 3, 3 * 40
    weights = torch.randn(18, 5, generator=torch.Generator().manual_seed(1))

    def act(obs: torch.Tensor) -> torch.Tensor:
        return (obs @ weights).argmax(-1)

    def policy(td: TensorDict) -> TensorDict:
        return td.set(("agents", "action"), act(td["agents", "observation"]))

    env = SpreadTorchRLEnv(num_envs=envs, seed=5)
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames)
    batch = next(iter(collector))
    collector.shutdown()
    ref = SpreadEnv(num_envs=envs, seed=5)
    obs = ref.reset()
    for t in range(frames // envs):
        assert torch.equal(batch["agents", "observation"][:, t], obs), t
        obs, reward, _, truncated, info = ref.step(act(obs))
        assert torch.equal(batch["next", "agents", "observation"][:, t], info["final_obs"]), t
        assert torch.equal(batch["next", "agents", "reward"][:, t, :, 0], reward), t
        assert torch.equal(batch["next", "truncated"][:, t, 0], truncated), t


def test_a_reset_of_running_episodes_draws_new_ones_only_there():
    env = SpreadTorchRLEnv(num_envs=3, seed=0)
    td = env.reset()
    for _ in range(5):
        td = env.rand_step(td)
        td = td["next"]
    before = td["agents", "observation"].clone()
    # As TorchRL asks: the input holds the data of the envs that go on.
    out = env.reset(td.set("_reset", torch.tensor([[True], [False], [False]])))
    assert env.spread_env.steps.tolist() == [0, 5, 5]
    assert torch.equal(out["agents", "observation"][1:], before[1:])
    assert not torch.equal(out["agents", "observation"][0], before[0])
    assert not out["done"].any()


def test_same_seed_same_rollout_and_another_seed_another():
    def rollout(seed: int) -> torch.Tensor:
        env = SpreadTorchRLEnv(num_envs=2)
        env.set_seed(seed)
        torch.manual_seed(0)  # rand_step's actions
        return env.rollout(30)["next", "agents", "observation"]

    assert torch.equal(rollout(4), rollout(4))
    assert not torch.equal(rollout(4), rollout(5))


def test_wraps_an_existing_env_and_refuses_anything_else():
    spread = SpreadEnv(SpreadConfig(n_agents=2), num_envs=5)
    env = SpreadTorchRLEnv(env=spread)
    assert env.spread_env is spread and env.batch_size == (5,) and env.n_agents == 2
    with pytest.raises(ValueError, match="env must be a SpreadEnv, got str"):
        SpreadTorchRLEnv(env="simple_spread")  # type: ignore[arg-type]


def test_the_docs_torchrl_snippet_runs_as_printed():
    readme = (Path(__file__).parents[2] / "docs" / "env.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    (snippet,) = [b for b in blocks if "SpreadTorchRLEnv" in b]
    scope: dict[str, object] = {}
    exec(snippet, scope)
    td = scope["td"]
    assert isinstance(td, TensorDict) and td.batch_size == (4096, 100)
    assert td["next", "truncated"][:, 24].all()
