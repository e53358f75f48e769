"""PettingZoo both ways: the reference env behind our batched API, and our env as a ParallelEnv.

* ``PettingZooSpreadEnv``: E copies of mpe2's ``simple_spread_v3.parallel_env`` wrapped with
  SuperSuit's ``pad_observations_v0`` and ``pad_action_space_v0`` exactly as the paper shows
  (section 4.1), stepped one after another behind ``SpreadEnv``'s API, so a trainer can run on
  ``env.backend: pettingzoo`` (the paper's setting) or ``torch`` (the fast one) unchanged. For
  simple_spread the padding is a no-op (every agent has the same spaces); we keep it so the
  pipeline is the paper's.
* ``SpreadParallelEnv``: a PettingZoo ``ParallelEnv`` over one ``SpreadEnv``, so the fast env drops
  into any PettingZoo pipeline. It passes PettingZoo's ``parallel_api_test`` and
  ``parallel_seed_test``.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv
from torch import Tensor

from spreadlab.envs.config import AGENT_SIZE, LANDMARK_SIZE
from spreadlab.envs.scenarios import agent_profile
from spreadlab.envs.spread import (
    MAX_SEED,
    N_ACTIONS,
    SENSITIVITY,
    BatchedEnv,
    SpreadConfig,
    SpreadEnv,
    SpreadState,
    _check_int,
    check_actions,
    check_state,
    contacts_per_agent,
    pairwise,
    to_envs_last,
)


def check_reference_supports(config: SpreadConfig) -> None:
    """A ValueError saying why, where mpe2 cannot run ``config`` (nothing is built)."""
    unsupported = [n for n in config.scenarios if n not in ("accel_spread", "max_speed")]
    if unsupported:
        raise ValueError(
            f"{unsupported[0]}: mpe2 has no such scenario, so the pettingzoo backend cannot "
            "run it; use the torch backend (mpe2 supports accel_spread and max_speed)"
        )
    if config.num_landmarks != config.n_agents:
        raise ValueError(
            f"n_landmarks must equal n_agents ({config.n_agents}) for the pettingzoo backend: "
            f"mpe2's simple_spread has one landmark per agent, got {config.num_landmarks}"
        )


def make_reference_env(config: SpreadConfig) -> Any:
    """mpe2 ``simple_spread_v3.parallel_env`` with the paper's SuperSuit padding."""
    check_reference_supports(config)
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # mpe2 imports pygame
    import supersuit as ss
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(
        N=config.n_agents,
        local_ratio=config.local_ratio,
        max_cycles=config.max_cycles,
        continuous_actions=config.continuous_actions,
        num_agent_neighbors=config.num_agent_neighbors,
        num_landmark_neighbors=config.num_landmark_neighbors,
    )
    if config.arena != 1.0:
        grow_world(env.unwrapped.scenario, config.arena)
    # mpe2 draws every env onto its own 700 x 700 surface (1.9 MB) even without a render mode,
    # where it never renders; the env is ours to draw (``draw_frame``), so the surface goes.
    env.unwrapped.screen = None
    env = ss.pad_observations_v0(env)
    env = ss.pad_action_space_v0(env)
    # Heterogeneous agents are mpe2's own per-agent accel and max_speed.
    agents = env.unwrapped.world.agents
    if config.accel_spread:
        for agent, accel in zip(
            agents, agent_profile(len(agents), SENSITIVITY, config.accel_spread), strict=True
        ):
            agent.accel = accel
    if config.max_speed is not None:
        for agent, speed in zip(
            agents, agent_profile(len(agents), config.max_speed, config.speed_spread), strict=True
        ):
            agent.max_speed = speed
    return env


def release_reference_envs(envs: list[Any]) -> None:
    """Let reference envs go. SuperSuit caches each wrapper's ``observation_space`` and
    ``action_space`` in an unbounded ``functools.lru_cache`` on the wrapper's class, keyed by
    the wrapper itself, so every env it ever wrapped stays alive for the whole process: a
    process evaluating run after run on mpe2 grew by about 2 MB per env and episode slot until
    it was killed. Clearing those caches (every wrapper class in the envs' chains) frees them;
    envs still in use refill their entries on their next call."""
    classes: set[type] = set()
    seen: set[int] = set()
    for env in envs:
        layer = env
        while layer is not None and id(layer) not in seen:
            seen.add(id(layer))
            classes.add(type(layer))
            layer = getattr(layer, "env", None) or getattr(layer, "aec_env", None)
    for cls in classes:
        for klass in cls.__mro__:
            for attr in vars(klass).values():
                if hasattr(attr, "cache_clear"):
                    attr.cache_clear()


def grow_world(scenario: Any, arena: float) -> None:
    """Make mpe2's ``reset_world`` spawn in [-arena, arena]^2: it draws [-1, 1]^2, and the same
    draws are scaled after it (mpe2 has no setting for the world's size; observations are
    computed from the positions when asked, so they follow)."""
    reset_world = scenario.reset_world

    def grown(world: Any, np_random: Any) -> None:
        reset_world(world, np_random)
        for entity in world.entities:
            entity.state.p_pos = entity.state.p_pos * arena

    scenario.reset_world = grown


class PettingZooSpreadEnv(BatchedEnv):
    """The reference simple_spread (mpe2 + SuperSuit) behind ``SpreadEnv``'s batched API.

    Env ``e`` is first reset with the e-th seed spawned from ``seed`` by numpy's ``SeedSequence``
    (so runs with seeds s and s + 1 share no env); later episodes continue that env's own
    generator, as a PettingZoo user looping over ``reset()`` would. Observations are mpe2's
    float32 values (converted to ``dtype``); rewards are mpe2's float64 values.
    """

    def __init__(
        self,
        config: SpreadConfig | None = None,
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dtype: str | torch.dtype = "float32",
    ) -> None:
        super().__init__(config, num_envs, device, seed, dtype)
        n, d = self.config.n_agents, self.config.obs_dim
        self._steps = torch.zeros(num_envs, dtype=torch.int64, device=self.device)  # [E]
        self._episode_return = torch.zeros((num_envs, n), dtype=self.dtype, device=self.device)
        self._obs = torch.zeros((num_envs, n, d), dtype=self.dtype, device=self.device)
        self.envs = [make_reference_env(self.config) for _ in range(num_envs)]
        self.agents: list[str] = list(self.envs[0].possible_agents)
        self.reset(seed)

    @property
    def state(self) -> SpreadState:
        """Positions and velocities read from the mpe2 worlds, ``[E, N, 2]`` etc."""
        worlds = [env.unwrapped.world for env in self.envs]
        return SpreadState(
            self._read(worlds, "agents", "p_pos"),
            self._read(worlds, "agents", "p_vel"),
            self._read(worlds, "landmarks", "p_pos"),
        )

    @property
    def steps(self) -> Tensor:
        """Steps taken in each env's current episode, ``[E]`` int64 (a copy)."""
        return self._steps.clone()

    def observations(self) -> Tensor:
        """The current observations ``[E, N, D]`` (those the last reset or step returned)."""
        return self._obs

    def _read(
        self, worlds: list[Any], group: str, field: str, dtype: torch.dtype | None = None
    ) -> Tensor:
        values = np.array([[getattr(x.state, field) for x in getattr(w, group)] for w in worlds])
        return torch.tensor(values, dtype=dtype or self.dtype, device=self.device)

    def reset(self, seed: int | None = None) -> Tensor:
        """Reset every env; with ``seed``, each env restarts from its own seed spawned from it."""
        env_seeds: list[int | None] = [None] * self.num_envs
        if seed is not None:
            self.seed = _check_int("seed", seed, 0, MAX_SEED)
            children = np.random.SeedSequence(self.seed).spawn(self.num_envs)
            env_seeds = [int(child.generate_state(1, np.uint64)[0] >> 1) for child in children]
        rows = []
        for env, env_seed in zip(self.envs, env_seeds, strict=True):
            obs, _ = env.reset(seed=env_seed)
            rows.append(self._stack(obs))
        self._steps.zero_()
        self._episode_return.zero_()
        self._obs = self._tensor(np.stack(rows))
        return self._obs

    def close(self) -> None:
        """Let the mpe2 envs go (``release_reference_envs``); the env is not stepped after it."""
        release_reference_envs(self.envs)
        self.envs = []

    def state_dict(self) -> dict[str, Any]:
        """The mpe2 worlds, their generators and our counters (for checkpoints)."""
        worlds = [env.unwrapped.world for env in self.envs]
        exact = torch.float64  # mpe2's own precision, so a restored world is the same world
        return {
            "agent_pos": self._read(worlds, "agents", "p_pos", exact).cpu(),
            "agent_vel": self._read(worlds, "agents", "p_vel", exact).cpu(),
            "landmark_pos": self._read(worlds, "landmarks", "p_pos", exact).cpu(),
            "steps": self._steps.cpu().clone(),
            "episode_return": self._episode_return.cpu().clone(),
            "obs": self._obs.cpu().clone(),
            "np_random": [_bit_generator_state(env.unwrapped.np_random) for env in self.envs],
            "seed": self.seed,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved (same config and E)."""
        if len(state["np_random"]) != self.num_envs:
            raise ValueError(
                f"env state: saved {len(state['np_random'])} envs, this backend has {self.num_envs}"
            )
        self.set_state(
            state["agent_pos"], state["agent_vel"], state["landmark_pos"], steps=state["steps"]
        )
        for env, rng_state in zip(self.envs, state["np_random"], strict=True):
            env.unwrapped.np_random.bit_generator.state = rng_state
        self._episode_return = state["episode_return"].to(self.device, self.dtype).clone()
        self._obs = state["obs"].to(self.device, self.dtype).clone()
        self.seed = int(state["seed"])

    def set_state(
        self,
        agent_pos: Tensor,
        agent_vel: Tensor,
        landmark_pos: Tensor,
        landmark_vel: Tensor | None = None,
        *,
        steps: Tensor | int = 0,
    ) -> Tensor:
        """Write a state into the mpe2 worlds (float64, as mpe2 stores it); returns observations.
        ``landmark_vel`` must be None (mpe2's landmarks do not move)."""
        if landmark_vel is not None:
            raise ValueError("landmark_vel needs moving landmarks, which mpe2 does not have")
        checked = check_state(
            self.config, self.num_envs, agent_pos, agent_vel, landmark_pos, steps, self.dtype
        )
        pos, vel, landmarks = (t.numpy() for t in checked[:3])
        steps_t = checked[3]
        for e, env in enumerate(self.envs):
            raw = env.unwrapped
            if not env.agents:  # a finished episode: start one so that agents are live
                env.reset()
            for i, agent in enumerate(raw.world.agents):
                agent.state.p_pos = pos[e, i].copy()
                agent.state.p_vel = vel[e, i].copy()
            for i, landmark in enumerate(raw.world.landmarks):
                landmark.state.p_pos = landmarks[e, i].copy()
            raw.steps = int(steps_t[e])
        self._steps = torch.as_tensor(steps_t, device=self.device)
        self._episode_return.zero_()
        self._obs = self._tensor(
            np.stack(
                [np.stack([env.unwrapped.observe(a) for a in self.agents]) for env in self.envs]
            )
        )
        return self._obs

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """Step every env; the same contract as ``SpreadEnv.step`` (auto-reset, ``info`` keys)."""
        checked = check_actions(actions, self.config, self.num_envs, torch.device("cpu"))
        acts = checked.numpy()
        if self.config.continuous_actions:
            acts = acts.astype(np.float32)
        obs_rows, reward_rows, final_rows, done_rows = [], [], [], []
        final_pos, final_landmarks = [], []
        for e, env in enumerate(self.envs):
            obs, rew, terms, truncs, _ = env.step(
                {a: acts[e, i] for i, a in enumerate(self.agents)}
            )
            final = self._stack(obs)
            done = all(terms[a] or truncs[a] for a in self.agents)
            world = env.unwrapped.world
            final_pos.append([a.state.p_pos.copy() for a in world.agents])
            final_landmarks.append([lm.state.p_pos.copy() for lm in world.landmarks])
            if done:
                obs, _ = env.reset()
                obs_rows.append(self._stack(obs))
            else:
                obs_rows.append(final)
            final_rows.append(final)
            reward_rows.append([rew[a] for a in self.agents])
            done_rows.append(done)
        reward_t = torch.tensor(reward_rows, dtype=self.dtype, device=self.device)
        truncated = torch.tensor(done_rows, dtype=torch.bool, device=self.device)
        terminated = torch.zeros_like(truncated)
        self._steps += 1
        self._episode_return += reward_t
        pos_t = torch.tensor(np.array(final_pos), dtype=self.dtype, device=self.device)
        _, dist = pairwise(to_envs_last(pos_t))
        collisions = contacts_per_agent(dist).sum(dim=0) / 2
        info = {
            "final_obs": self._tensor(np.stack(final_rows)),
            "final_agent_pos": pos_t,
            "final_landmark_pos": torch.tensor(
                np.array(final_landmarks), dtype=self.dtype, device=self.device
            ),
            "episode_return": self._episode_return.clone(),
            "episode_length": self._steps.clone(),
            "collisions": collisions,
        }
        self._steps.masked_fill_(truncated, 0)
        self._episode_return.masked_fill_(truncated.view(-1, 1), 0.0)
        self._obs = self._tensor(np.stack(obs_rows))
        return self._obs, reward_t, terminated, truncated, info

    def _stack(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([obs[a] for a in self.agents])

    def _tensor(self, array: np.ndarray) -> Tensor:
        return torch.as_tensor(array, device=self.device).to(self.dtype)


class SpreadParallelEnv(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over one ``SpreadEnv`` (agents ``agent_0`` ... ``agent_{N-1}``).

    Spaces, names and episode ends are those of mpe2's simple_spread_v3: ``Box(-inf, inf, (D,))``
    float32 observations, ``Discrete(5)`` or ``Box(0, 1, (5,))`` actions, every agent truncated
    after ``max_cycles`` steps. Without a seed, the first ``reset`` draws one from the OS.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "spreadlab_spread_v0",
        "render_modes": ["human", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        config: SpreadConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: str | torch.dtype = "float32",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = ", ".join(self.metadata["render_modes"])
            raise ValueError(f"render_mode must be None, {modes}; got {render_mode!r}")
        self.render_mode = render_mode
        self._window: Any = None  # the pygame display and clock of render_mode="human"
        self._clock: Any = None
        self.config = config if config is not None else SpreadConfig()
        self._env = SpreadEnv(self.config, num_envs=1, device=device, dtype=dtype, seed=0)
        self._seeded = False
        n, d = self.config.n_agents, self.config.obs_dim
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        inf = np.float32(np.inf)
        self.observation_spaces = {
            a: spaces.Box(-inf, inf, shape=(d,), dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces: dict[str, spaces.Space[Any]] = {
            a: (
                spaces.Box(0.0, 1.0, shape=(N_ACTIONS,), dtype=np.float32)
                if self.config.continuous_actions
                else spaces.Discrete(N_ACTIONS)
            )
            for a in self.possible_agents
        }
        self.state_space = spaces.Box(-inf, inf, shape=(self.config.state_dim,), dtype=np.float32)
        self._last_obs = self._env.observations()
        self._positions = self._current_positions()

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is None and not self._seeded:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        if seed is not None:
            seed = int(seed) % (MAX_SEED + 1)  # any int, folded into 0..MAX_SEED
            self._seeded = True
        obs = self._env.reset(seed=seed)
        self.agents = self.possible_agents[:]
        self._last_obs = obs
        self._positions = self._current_positions()
        if self.render_mode == "human":
            self.render()
        return self._obs_dict(obs), {a: {} for a in self.agents}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self.agents:
            raise ValueError("step() needs live agents: the episode has ended, call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions are missing for {', '.join(missing)}")
        if self.config.continuous_actions:
            batch = torch.as_tensor(
                np.stack([np.asarray(actions[a], dtype=np.float32) for a in self.agents])
            )[None]
        else:
            # No int() here: a float "action" must fail the dtype check, not be truncated.
            batch = torch.as_tensor(np.array([actions[a] for a in self.agents]))[None]
        _, reward_t, terminated, truncated, info = self._env.step(batch)
        obs = info["final_obs"]  # the env auto-resets; PettingZoo wants the episode's last obs
        self._last_obs = obs
        ended = bool(terminated[0] or truncated[0])
        # Mid-episode, the state is this step's (with deliveries, landmarks that respawned);
        # at the end the env has reset inside, so the frame is the episode's final positions.
        self._positions = (
            (
                info["final_agent_pos"][0].to(torch.float64).cpu().numpy(),
                info["final_landmark_pos"][0].to(torch.float64).cpu().numpy(),
            )
            if ended
            else self._current_positions()
        )
        rewards = reward_t[0].tolist()
        agents = self.agents
        infos: dict[str, dict[str, Any]] = {a: {} for a in agents}
        rewards_d = {a: float(rewards[i]) for i, a in enumerate(agents)}
        terminations = {a: bool(terminated[0]) for a in agents}
        truncations = {a: bool(truncated[0]) for a in agents}
        if ended:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return self._obs_dict(obs), rewards_d, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state: every agent's observation, concatenated (as mpe2's ``state()``)."""
        return self._last_obs.reshape(-1).to(torch.float32).cpu().numpy()

    def render(self) -> np.ndarray | None:
        """The current step, framed as mpe2 frames it: ``rgb_array``, a ``[700, 700, 3]`` uint8
        image; ``human``, the same frame in a pygame window at ``render_fps``; None without a
        mode. After an episode's last step it shows where that episode ended."""
        if self.render_mode is None:
            return None
        frame = draw_frame(*self._positions)
        if self.render_mode == "rgb_array":
            return frame
        import pygame

        if self._window is None:
            pygame.display.init()
            self._window = pygame.display.set_mode(frame.shape[1::-1])
            pygame.display.set_caption(self.metadata["name"])
            self._clock = pygame.time.Clock()
        pygame.surfarray.blit_array(self._window, frame.transpose(1, 0, 2))
        pygame.event.pump()  # keeps the window responsive
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = self._clock = None

    def _current_positions(self) -> tuple[np.ndarray, np.ndarray]:
        state = self._env.state
        return (
            state.agent_pos[0].to(torch.float64).cpu().numpy(),
            state.landmark_pos[0].to(torch.float64).cpu().numpy(),
        )

    def _obs_dict(self, obs: Tensor) -> dict[str, np.ndarray]:
        rows = obs[0].to(torch.float32).cpu().numpy()
        return {a: rows[i] for i, a in enumerate(self.possible_agents)}


def _bit_generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy generator's state as plain dicts and ints (what a weights-only load accepts)."""
    state: dict[str, Any] = dict(rng.bit_generator.state)
    return state


FRAME_SIZE = 700
"""Width and height of a rendered frame in pixels (mpe2's)."""
AGENT_RGB = (70, 70, 170)
LANDMARK_RGB = (50, 50, 50)
"""mpe2's simple_spread colours (agents 0.35, 0.35, 0.85 and landmarks 0.25 grey, times 200)."""


def draw_frame(
    agent_pos: np.ndarray, landmark_pos: np.ndarray, size: int = FRAME_SIZE
) -> np.ndarray:
    """One ``[size, size, 3]`` uint8 image of agents ``[N, 2]`` and landmarks ``[L, 2]``: white,
    y up, the view zoomed so the farthest entity from the origin sits at 90% of the half-width
    (as mpe2 frames it), every entity an outlined disc of its true size on that scale (mpe2
    scales its discs by the zoom at reset instead), landmarks drawn over agents."""
    import pygame

    surface = pygame.Surface((size, size))
    surface.fill((255, 255, 255))
    reach = float(np.abs(np.concatenate([agent_pos, landmark_pos])).max(initial=0.0))
    scale = 0.9 * (size / 2) / max(reach, 1e-6)

    def disc(pos: np.ndarray, radius: float, rgb: tuple[int, int, int]) -> None:
        centre = (size / 2 + pos[0] * scale, size / 2 - pos[1] * scale)
        pygame.draw.circle(surface, rgb, centre, max(1.0, radius * scale))
        pygame.draw.circle(surface, (0, 0, 0), centre, max(1.0, radius * scale), 1)

    for pos in agent_pos:  # landmarks over agents, in mpe2's order
        disc(pos, AGENT_SIZE, AGENT_RGB)
    for pos in landmark_pos:
        disc(pos, LANDMARK_SIZE, LANDMARK_RGB)
    return np.ascontiguousarray(pygame.surfarray.array3d(surface).transpose(1, 0, 2))


def parallel_env(
    render_mode: str | None = None,
    device: str | torch.device = "cpu",
    dtype: str | torch.dtype = "float32",
    **settings: Any,
) -> SpreadParallelEnv:
    """PettingZoo's constructor convention (as ``mpe2.simple_spread_v3.parallel_env``):
    ``parallel_env(n_agents=3, max_cycles=25, render_mode="rgb_array")``, any ``SpreadConfig``
    field by name."""
    try:
        config = SpreadConfig(**settings)
    except TypeError as err:  # an unknown field
        raise ValueError(f"parallel_env: {err}") from None
    return SpreadParallelEnv(config, device, dtype, render_mode)


def env(**kwargs: Any) -> Any:
    """The same env as a PettingZoo AEC env (``parallel_to_aec`` of ``parallel_env(**kwargs)``),
    agents acting one after the other as mpe2's ``env()`` does."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(**kwargs))
