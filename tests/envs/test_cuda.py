"""The env on CUDA, where a GPU is present (skipped elsewhere): parity and reproducibility."""

from __future__ import annotations

import pytest
import torch

from spreadlab.envs.parity import compare_episode
from spreadlab.envs.spread import SpreadConfig, SpreadEnv

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.mark.parametrize("continuous", [False, True])
def test_float64_on_cuda_matches_mpe2(continuous):
    cfg = SpreadConfig(n_agents=5, continuous_actions=continuous)
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64", device="cuda")
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


@pytest.mark.parametrize("compile", [False, True])
def test_same_seed_same_episodes_on_cuda(compile):
    def rollout() -> list[torch.Tensor]:
        env = SpreadEnv(
            SpreadConfig(n_agents=10), num_envs=512, device="cuda", seed=3, compile=compile
        )
        g = torch.Generator(device="cuda").manual_seed(0)
        out = []
        for _ in range(60):
            actions = torch.randint(0, 5, (512, 10), generator=g, device="cuda")
            out.append(env.step(actions)[0].cpu())
        return out

    for a, b in zip(rollout(), rollout(), strict=True):
        assert torch.equal(a, b)


def test_the_torchrl_env_on_cuda_passes_its_spec_check_and_stays_there():
    pytest.importorskip("torchrl", reason="the torchrl extra is not installed")
    from torchrl.envs.utils import check_env_specs

    from spreadlab.envs.torchrl import SpreadTorchRLEnv

    env = SpreadTorchRLEnv(SpreadConfig(n_agents=4), num_envs=64, device="cuda", seed=0)
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)
    assert td.device.type == "cuda" and td["next", "agents", "reward"].is_cuda
    assert td["next", "truncated"][:, 24].all()
