"""Run mpe2's own simple_spread_v3 beside SpreadEnv from the same state and actions, and compare.

Used by the parity tests and by ``benchmarks/parity_drift.py``; also a way for a user to check a
new device or dtype (``compare_episode(cfg, seed, "float32", device="cuda")``). The reference is
mpe2 built as a user would build it, deliberately not ``spreadlab.envs.pettingzoo``, so that a bug
in our backend cannot hide a bug in the batched env.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
from mpe2 import simple_spread_v3

from spreadlab.envs.spread import SpreadConfig, SpreadEnv


def make_mpe2(cfg: SpreadConfig) -> Any:
    """mpe2's parallel simple_spread_v3 with the settings of ``cfg`` (one landmark per agent)."""
    return simple_spread_v3.parallel_env(
        N=cfg.n_agents,
        local_ratio=cfg.local_ratio,
        max_cycles=cfg.max_cycles,
        continuous_actions=cfg.continuous_actions,
    )


def mpe2_state(env: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The float64 state of an mpe2 parallel env as [1, N, 2], [1, N, 2], [1, L, 2] tensors."""
    world = env.unwrapped.world
    pos = np.array([a.state.p_pos for a in world.agents])[None]
    vel = np.array([a.state.p_vel for a in world.agents])[None]
    landmarks = np.array([lm.state.p_pos for lm in world.landmarks])[None]
    return torch.tensor(pos), torch.tensor(vel), torch.tensor(landmarks)


def random_actions(cfg: SpreadConfig, rng: np.random.Generator) -> np.ndarray:
    """Uniform random actions for one step: int [N], or float32 [N, 5] in [0, 1]."""
    if cfg.continuous_actions:
        return rng.random((cfg.n_agents, 5)).astype(np.float32)
    return rng.integers(0, 5, cfg.n_agents)


@dataclass
class EpisodeGap:
    """Largest absolute differences over an episode, and how many contacts it had."""

    obs: float = 0.0
    reward: float = 0.0
    state: float = 0.0
    contacts: float = 0.0
    compiled: bool = False

    def update(self, obs: float, reward: float, state: float) -> None:
        self.obs = max(self.obs, obs)
        self.reward = max(self.reward, reward)
        self.state = max(self.state, state)


def compare_episode(
    cfg: SpreadConfig, seed: int, dtype: str, resync: bool = False, **env_kwargs: Any
) -> EpisodeGap:
    """Run one mpe2 episode and SpreadEnv beside it from the same start and actions.

    ``resync=False``: SpreadEnv runs free for the whole episode (errors accumulate).
    ``resync=True``: before each step SpreadEnv is put into mpe2's exact state, so each
    gap measures one transition. Also checks that both end after exactly max_cycles steps.
    """
    ref = make_mpe2(cfg)
    obs, _ = ref.reset(seed=seed)
    ours = SpreadEnv(cfg, num_envs=1, dtype=dtype, **env_kwargs)
    ours_obs = ours.set_state(*mpe2_state(ref))
    gap = EpisodeGap()
    names = list(ref.agents)
    ref_obs = np.stack([obs[a] for a in names])
    gap.update(float(np.abs(ours_obs[0].double().cpu().numpy() - ref_obs).max()), 0.0, 0.0)
    rng = np.random.default_rng(seed + 1000)
    for t in range(cfg.max_cycles):
        if resync:
            ours.set_state(*mpe2_state(ref), steps=t)
        act = random_actions(cfg, rng)
        obs, rew, _, trunc, _ = ref.step({a: act[i] for i, a in enumerate(names)})
        _, reward, terminated, truncated, info = ours.step(torch.as_tensor(act)[None])
        ref_obs = np.stack([obs[a] for a in names])
        ref_rew = np.array([rew[a] for a in names])
        ref_state = ref.state()
        final = info["final_obs"][0].double().cpu().numpy()
        gap.update(
            float(np.abs(final - ref_obs).max()),
            float(np.abs(reward[0].double().cpu().numpy() - ref_rew).max()),
            float(np.abs(final.reshape(-1) - ref_state).max()),
        )
        gap.contacts += float(info["collisions"][0])
        last = t == cfg.max_cycles - 1
        if not bool(truncated[0]) == last == all(trunc.values()) or bool(terminated[0]):
            raise AssertionError(f"episode ends differ at step {t + 1} of {cfg.max_cycles}")
    if ref.agents:
        raise AssertionError("mpe2 did not end the episode after max_cycles steps")
    gap.compiled = ours.compiled
    return gap
