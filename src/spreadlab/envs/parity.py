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
from mpe2._mpe_utils.core import Landmark
from pettingzoo.utils.env_logger import EnvLogger

from spreadlab.envs.pettingzoo import grow_world
from spreadlab.envs.scenarios import agent_profile
from spreadlab.envs.spread import SENSITIVITY, SpreadConfig, SpreadEnv


def make_mpe2(cfg: SpreadConfig, seed: int) -> Any:
    """mpe2's parallel simple_spread_v3 with the settings of ``cfg``, reset with ``seed``.

    mpe2 builds one landmark per agent. For ``n_landmarks != n_agents`` the world's landmark list
    is cut or extended (new ones placed uniformly in [-1, 1]^2, like mpe2's own): its scenario
    code loops over ``world.landmarks`` for observations and rewards, so this is the same task
    with L landmarks, computed by mpe2. A grown world (``cfg.arena != 1``) scales mpe2's spawn
    draws (``grow_world``, which the pettingzoo backend uses too; mpe2 has no such setting).
    """
    env = simple_spread_v3.parallel_env(
        N=cfg.n_agents,
        local_ratio=cfg.local_ratio,
        max_cycles=cfg.max_cycles,
        continuous_actions=cfg.continuous_actions,
        num_agent_neighbors=cfg.num_agent_neighbors,
        num_landmark_neighbors=cfg.num_landmark_neighbors,
    )
    if cfg.arena != 1.0:
        grow_world(env.unwrapped.scenario, cfg.arena)
    env.reset(seed=seed)
    world = env.unwrapped.world
    # Heterogeneous agents: mpe2's own per-agent accel and max_speed.
    n = cfg.n_agents
    accels = agent_profile(n, SENSITIVITY, cfg.accel_spread) if cfg.accel_spread else [None] * n
    speeds = (
        [None] * n if cfg.max_speed is None else agent_profile(n, cfg.max_speed, cfg.speed_spread)
    )
    for agent, accel, speed in zip(world.agents, accels, speeds, strict=True):
        agent.accel, agent.max_speed = accel, speed
    extra = cfg.num_landmarks - len(world.landmarks)
    if extra < 0:
        world.landmarks = world.landmarks[: cfg.num_landmarks]
    rng = np.random.default_rng(seed)
    for i in range(extra):
        landmark = Landmark()
        landmark.name = f"landmark {cfg.n_agents + i}"
        landmark.collide = False
        landmark.movable = False
        landmark.state.p_pos = rng.uniform(-1, 1, world.dim_p) * cfg.arena
        landmark.state.p_vel = np.zeros(world.dim_p)
        world.landmarks.append(landmark)
    return env


def mpe2_state(env: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The float64 state of an mpe2 parallel env as [1, N, 2], [1, N, 2], [1, L, 2] tensors."""
    world = env.unwrapped.world
    pos = np.array([a.state.p_pos for a in world.agents])[None]
    vel = np.array([a.state.p_vel for a in world.agents])[None]
    landmarks = np.array([lm.state.p_pos for lm in world.landmarks])[None]
    return torch.tensor(pos), torch.tensor(vel), torch.tensor(landmarks)


def random_actions(cfg: SpreadConfig, rng: np.random.Generator, spill: float = 0.0) -> np.ndarray:
    """Uniform random actions for one step: int [N], or float32 [N, 5] in [-spill, 1 + spill]
    (values outside [0, 1] exercise the clipping)."""
    if cfg.continuous_actions:
        low, high = -spill, 1.0 + spill
        return (low + (high - low) * rng.random((cfg.n_agents, 5))).astype(np.float32)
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
    cfg: SpreadConfig,
    seed: int,
    dtype: str,
    resync: bool = False,
    spill: float = 0.0,
    **env_kwargs: Any,
) -> EpisodeGap:
    """Run one mpe2 episode and SpreadEnv beside it from the same start and actions.

    ``resync=False``: SpreadEnv runs free for the whole episode (errors accumulate).
    ``resync=True``: before each step SpreadEnv is put into mpe2's exact state, so each
    gap measures one transition. ``spill`` widens continuous actions beyond [0, 1]. Also checks
    that both end after exactly max_cycles steps.
    """
    ref = make_mpe2(cfg, seed)
    ours = SpreadEnv(cfg, num_envs=1, dtype=dtype, **env_kwargs)
    ours_obs = ours.set_state(*mpe2_state(ref))
    gap = EpisodeGap()
    names = list(ref.agents)
    ref_obs = np.stack([ref.unwrapped.observe(a) for a in names])
    gap.update(float(np.abs(ours_obs[0].double().cpu().numpy() - ref_obs).max()), 0.0, 0.0)
    rng = np.random.default_rng(seed + 1000)
    for t in range(cfg.max_cycles):
        if resync:
            ours.set_state(*mpe2_state(ref), steps=t)
        act = random_actions(cfg, rng, spill)
        EnvLogger.suppress_output()  # mpe2 warns on every clipped action; clipping is the point
        try:
            obs, rew, _, trunc, _ = ref.step({a: act[i] for i, a in enumerate(names)})
        finally:
            EnvLogger.unsuppress_output()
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
