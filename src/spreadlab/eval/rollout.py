"""Deterministic evaluation rollouts: E fresh episodes at once, recorded as ``metrics.Episodes``.

A policy here is any callable ``obs [E, N, D] -> (actions [E, N], probs [E, N, 5] | None)``, so
learned agents, scripted planners and random play are scored the same way. Evaluation envs are
seeded apart from training envs (same seed -> same evaluation episodes, whatever was trained).
They run on the batched env (``backend="torch"``) or on mpe2 itself (``backend="pettingzoo"``, the
reference: the same seed gives other episodes there, drawn by mpe2's own generators).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from spreadlab.envs import make_env
from spreadlab.envs.spread import BatchedEnv, SpreadConfig
from spreadlab.eval.metrics import Episodes

Policy = Callable[[Tensor], tuple[Tensor, Tensor | None]]

EVAL_SEED_OFFSET = 1_000_003
"""Evaluation seed = training seed + this, so evaluation episodes never replay training ones."""


@torch.no_grad()
def rollout_episodes(
    policy: Policy,
    env_cfg: SpreadConfig,
    episodes: int,
    seed: int = 0,
    device: str | torch.device = "cpu",
    backend: str = "torch",
) -> Episodes:
    """Play ``episodes`` whole episodes (``max_cycles`` steps each) in one batched env of
    ``backend`` (``make_env``'s)."""
    env = make_env(env_cfg, backend, num_envs=episodes, device=device, seed=seed + EVAL_SEED_OFFSET)
    try:
        return _play(policy, env, env_cfg)
    finally:
        env.close()  # mpe2's envs would outlive the call (PettingZooSpreadEnv.close)


def _play(policy: Policy, env: BatchedEnv, env_cfg: SpreadConfig) -> Episodes:
    obs = env.reset()
    moving = bool(env_cfg.landmark_speed) or env_cfg.delivery_hold is not None
    fixed = env.state.landmark_pos.cpu().numpy().copy()
    landmarks: list[np.ndarray] = []
    pos, rewards, actions, probs = [], [], [], []
    for _ in range(env_cfg.max_cycles):
        act, p = policy(obs)
        obs, reward, _, _, info = env.step(act)
        pos.append(info["final_agent_pos"].cpu().numpy().copy())
        rewards.append(reward.cpu().numpy())
        actions.append(act.cpu().numpy())
        if p is not None:
            probs.append(p.cpu().numpy())
        if moving:  # where the landmarks were when the step's reward was paid
            landmarks.append(info["final_landmark_pos"].cpu().numpy().copy())
    delivered = env_cfg.delivery_hold is not None
    return Episodes(
        agent_pos=np.stack(pos, axis=1),
        landmark_pos=np.stack(landmarks, axis=1) if moving else fixed,
        rewards=np.stack(rewards, axis=1),
        actions=np.stack(actions, axis=1),
        probs=np.stack(probs, axis=1) if probs else None,
        deliveries=info["deliveries"].cpu().numpy() if delivered else None,
        delivery_steps=info["delivery_steps"].cpu().numpy() if delivered else None,
    )
