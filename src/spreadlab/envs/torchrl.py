"""The batched env as a TorchRL ``EnvBase``, for TorchRL and BenchMARL users.

``SpreadTorchRLEnv`` wraps one ``SpreadEnv`` (batch size ``[E]``) and lays its data out as
TorchRL's own VMAS wrapper does, with one group ``agents``:

* ``("agents", "observation")`` ``[E, N, D]``; ``("agents", "action")`` ``[E, N]`` int64
  (``Categorical(5)``) or ``[E, N, 5]`` in [0, 1] with ``continuous_actions``;
  ``("agents", "reward")`` ``[E, N, 1]``;
* ``done``, ``terminated`` and ``truncated`` ``[E, 1]`` at the root, kept apart: simple_spread
  episodes end only by truncation, after ``max_cycles`` steps, so ``terminated`` stays false and
  a value-bootstrapping learner bootstraps through the time limit.

``SpreadEnv`` resets finished envs by itself. Here a step's ``next`` holds the episode's last
observation (``info["final_obs"]``), and the reset TorchRL then asks for (``_reset`` on the done
envs) hands over the episode ``SpreadEnv`` already drew, so a TorchRL rollout walks exactly the
episodes ``SpreadEnv`` walks for the same seed and actions. A reset of a running episode draws
a new one (``SpreadEnv.reset_envs``).

Needs the optional extra ``spreadlab[torchrl]`` (torchrl and tensordict).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from spreadlab.envs.spread import MAX_SEED, N_ACTIONS, SpreadConfig, SpreadEnv

GROUP = "agents"


class SpreadTorchRLEnv(EnvBase):
    """E simple_spread worlds as one TorchRL env of batch size ``[E]`` (see the module doc).

    ``env`` wraps an existing ``SpreadEnv``; otherwise one is built from ``config``,
    ``num_envs``, ``device``, ``seed``, ``dtype`` and ``compile``.
    """

    def __init__(
        self,
        config: SpreadConfig | None = None,
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dtype: str | torch.dtype = "float32",
        compile: bool = False,
        env: SpreadEnv | None = None,
    ) -> None:
        if env is None:
            env = SpreadEnv(config, num_envs, device=device, seed=seed, dtype=dtype,
                            compile=compile)  # fmt: skip
        elif not isinstance(env, SpreadEnv):
            raise ValueError(f"env must be a SpreadEnv, got {type(env).__name__}")
        super().__init__(device=env.device, batch_size=torch.Size([env.num_envs]))
        self._env = env
        # Envs whose episode ended at the last step: SpreadEnv already holds their next episode,
        # which the reset TorchRL asks for next hands over without drawing another.
        self._pending = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
        self._make_specs()

    @property
    def spread_env(self) -> SpreadEnv:
        """The wrapped ``SpreadEnv``."""
        return self._env

    @property
    def n_agents(self) -> int:
        return self._env.n_agents

    def _make_specs(self) -> None:
        env, cfg = self._env, self._env.config
        e, n, dev = env.num_envs, env.n_agents, env.device
        if cfg.continuous_actions:
            action: Any = Bounded(0.0, 1.0, shape=(e, n, N_ACTIONS), dtype=env.dtype, device=dev)
        else:
            action = Categorical(N_ACTIONS, shape=(e, n), dtype=torch.int64, device=dev)
        group = (e, n)
        self.full_observation_spec = Composite(
            {GROUP: Composite(
                {"observation": Unbounded(shape=(e, n, cfg.obs_dim), dtype=env.dtype, device=dev)},
                shape=group, device=dev)},
            shape=(e,), device=dev,
        )  # fmt: skip
        self.full_action_spec = Composite(
            {GROUP: Composite({"action": action}, shape=group, device=dev)},
            shape=(e,), device=dev,
        )  # fmt: skip
        self.full_reward_spec = Composite(
            {GROUP: Composite(
                {"reward": Unbounded(shape=(e, n, 1), dtype=env.dtype, device=dev)},
                shape=group, device=dev)},
            shape=(e,), device=dev,
        )  # fmt: skip
        flag = Categorical(2, shape=(e, 1), dtype=torch.bool, device=dev)
        self.full_done_spec = Composite(
            {"done": flag, "terminated": flag.clone(), "truncated": flag.clone()},
            shape=(e,), device=dev,
        )  # fmt: skip

    def _observation(self, obs: torch.Tensor) -> TensorDict:
        return TensorDict(
            {GROUP: TensorDict({"observation": obs.clone()}, batch_size=obs.shape[:2])},
            batch_size=self.batch_size, device=self.device,
        )  # fmt: skip

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:  # a reset of every env: new episodes everywhere
            obs = self._env.reset()
        else:
            fresh = mask.reshape(-1).to(self._env.device) & ~self._pending
            if bool(fresh.any()):
                self._env.reset_envs(fresh)
            self._pending &= ~mask.reshape(-1).to(self._env.device)
            obs = self._env.observations()
        if mask is None:
            self._pending.zero_()
        out = self._observation(obs)
        false = torch.zeros((self._env.num_envs, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action"))
        _, reward, terminated, truncated, info = self._env.step(actions)
        ended = terminated | truncated  # [E]
        self._pending = ended.clone()
        out = self._observation(info["final_obs"])
        out.set((GROUP, "reward"), reward.unsqueeze(-1).clone())
        out.update({
            "done": ended.unsqueeze(-1),
            "terminated": terminated.unsqueeze(-1).clone(),
            "truncated": truncated.unsqueeze(-1).clone(),
        })  # fmt: skip
        return out

    def _set_seed(self, seed: int | None) -> None:
        """Restart the generator from ``seed`` (folded into 0..MAX_SEED) and draw new episodes
        everywhere, as ``SpreadEnv.reset(seed=seed)`` does."""
        if seed is not None:
            self._env.reset(seed=int(seed) % (MAX_SEED + 1))
            self._pending.zero_()
