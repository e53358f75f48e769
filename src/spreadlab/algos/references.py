"""Two reference policies that frame every learned number: ``random`` (the floor) and
``scripted`` (an oracle close to the ceiling). Neither trains; ``spreadlab train algo=scripted``
writes an ordinary run directory (one row, a checkpoint, the final evaluation) so that ``eval``,
``report`` and ``render`` work on it unchanged.

The scripted oracle is decentralised like the learned policies: each agent reads only its own
observation, which holds every landmark and every other agent relative to itself. From it each
agent solves the same minimum-cost assignment of agents to landmarks (scipy's Hungarian solver on
distances) and steers toward its own landmark by model-predictive control with the env's own
integrator: of every sequence of ``horizon`` actions it takes the first action of the one whose
predicted positions stay nearest the landmark (and whose resting point afterwards is near it
too), with a penalty for coming within touching distance (2 x 0.15) of another agent, whose
velocity it cannot see and assumes zero; it re-plans every step. Where the observation holds
the landmarks' velocities (``env.observe_landmark_velocity``) it plans against their motion: it
intercepts them, their reflections at the walls included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from spreadlab.common import validation as check
from spreadlab.envs import scenarios
from spreadlab.envs.config import FULL_VIEW, View
from spreadlab.envs.spread import (
    ACTION_DIRECTIONS,
    AGENT_SIZE,
    DAMPING,
    DT,
    N_ACTIONS,
    SENSITIVITY,
    BatchedEnv,
)
from spreadlab.eval.rollout import Policy
from spreadlab.roles import Role


@dataclass(frozen=True)
class RandomConfig:
    """The uniform random policy (no settings that matter; ``num_envs`` is unused)."""

    ROLES: ClassVar[dict[str, Role]] = {"num_envs": Role.FIXED}
    """Keys a resumed run must keep (the env a checkpoint holds)."""

    num_envs: int = 1
    """Unused: references step no training env (kept so every algorithm has the key)."""

    def __post_init__(self) -> None:
        check.at_least(self, ("num_envs",), 1)


@dataclass(frozen=True)
class ScriptedConfig:
    """The assignment-and-lookahead oracle."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        ("num_envs", "horizon", "collision_weight"), Role.FIXED
    )
    """Keys a resumed run must keep (the env a checkpoint holds, and the policy itself)."""

    num_envs: int = 1
    """Unused: references step no training env (kept so every algorithm has the key)."""
    horizon: int = 3
    """Steps of lookahead, 1-4 (5**horizon action sequences are scored per agent and step); 1 is
    a resting-point-only controller, much weaker than 3 (docs/training.md measures both)."""
    collision_weight: float = 0.5
    """Penalty per unit of predicted overlap with another agent; 0 ignores collisions."""

    def __post_init__(self) -> None:
        check.at_least(self, ("num_envs",), 1)
        check_planner(self)


def check_planner(cfg: Any) -> None:
    """The planner's settings of a config that has them (``horizon``, ``collision_weight``)."""
    check.at_least(cfg, ("horizon",), 1)
    check.at_least(cfg, ("collision_weight",), 0)
    if cfg.horizon > 4:  # 5**H sequences x agents x envs: H = 5 needs GBs at 1,000 envs
        raise ValueError(f"horizon must be <= 4 (5**horizon sequences), got {cfg.horizon}")


def parse_observation(
    obs: Tensor, n_landmarks: int, n_others: int | None = None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``obs [E, N, D]`` -> velocity ``[E, N, 2]``, position ``[E, N, 2]``, landmarks relative
    to the observer ``[E, N, L, 2]``, other agents relative to it ``[E, N, N-1, 2]``; under a
    k-nearest view ``n_landmarks`` and ``n_others`` are its slots (nearest first)."""
    e, n, _ = obs.shape
    m = n - 1 if n_others is None else n_others
    vel, pos = obs[..., 0:2], obs[..., 2:4]
    land = obs[..., 4 : 4 + 2 * n_landmarks].reshape(e, n, n_landmarks, 2)
    start = 4 + 2 * n_landmarks
    others = obs[..., start : start + 2 * m].reshape(e, n, m, 2)
    return vel, pos, land, others


def assigned_targets(
    land_rel: Tensor, others_rel: Tensor, index_order: bool = True, shared: bool = False
) -> Tensor:
    """Each agent's own landmark (relative to itself) ``[E, N, 2]``, from its own view: the slot
    ``assigned_landmarks`` gives it."""
    slot = assigned_landmarks(land_rel, others_rel, index_order, shared)
    return land_rel.gather(2, slot[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)


def assigned_landmarks(
    land_rel: Tensor, others_rel: Tensor, index_order: bool = True, shared: bool = False
) -> Tensor:
    """Each agent's own landmark, as its slot in the agent's view ``[E, N]`` (int64).

    Agent i rebuilds everyone it sees relative to itself (0 for itself, ``others_rel`` for the
    others), solves the minimum-total-distance assignment of those agents to the landmarks it
    sees, and keeps the landmark given to i. With fewer landmarks than agents, unassigned agents
    head for their nearest landmark. ``index_order``: ``others_rel`` holds every other agent in
    index order (the full view), so agent i takes row i and every agent solves the same problem;
    otherwise (a k-nearest view) it takes row 0 before its neighbours.

    ``shared`` (the full view of both): every agent's problem is then the same one, since the
    distances between agents and landmarks do not depend on who observes them, so it is solved
    once per env from agent 0's view and each agent takes its own row (what each would compute,
    up to float rounding; N times fewer assignments, which is what makes N = 100 affordable).
    """
    e, n = land_rel.shape[:2]
    rel = land_rel.detach().cpu().numpy().astype(np.float64)
    oth = others_rel.detach().cpu().numpy().astype(np.float64)
    slot = np.zeros((e, n), dtype=np.int64)
    if shared:
        everyone = np.insert(oth[:, 0], 0, 0.0, axis=1)  # [E, N, 2], relative to agent 0
        for env in range(e):
            cost = _distances(everyone[env], rel[env, 0])
            rows, cols = linear_sum_assignment(cost)
            landmark = cost.argmin(axis=1)  # agents the matching leaves out: their nearest
            landmark[rows] = cols
            slot[env] = landmark
        return torch.as_tensor(slot, device=land_rel.device)
    for i in range(n):
        row = i if index_order else 0
        # Everyone agent i sees, relative to it: [E, M + 1, 2], agent i at the origin.
        everyone = np.insert(oth[:, i], row, 0.0, axis=1)
        for env in range(e):
            cost = _distances(everyone[env], rel[env, i])
            rows, cols = linear_sum_assignment(cost)
            mine = cols[rows == row]
            slot[env, i] = mine[0] if mine.size else int(np.argmin(cost[row]))
    return torch.as_tensor(slot, device=land_rel.device)


def _distances(agents: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """``[M, 2]`` agents and ``[L, 2]`` landmarks (relative to one observer) -> ``[M, L]``."""
    return np.linalg.norm(agents[:, None, :] - landmarks[None, :, :], axis=-1)


LOOKAHEAD_ELEMENTS = 1 << 25
"""Elements of the largest tensor one lookahead call builds (128 MB in float32)."""


def action_sequences(horizon: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Every sequence of ``horizon`` discrete actions as force directions, ``[5**H, H, 2]``."""
    directions = torch.tensor(ACTION_DIRECTIONS, dtype=dtype, device=device)
    index = torch.cartesian_prod(*[torch.arange(N_ACTIONS, device=device)] * horizon)
    return directions[index.reshape(-1, horizon)]


def lookahead_actions(
    vel: Tensor, target_rel: Tensor, others_rel: Tensor, weight: float, horizon: int
) -> Tensor:
    """The first action ``[E, N]`` of the action sequence whose predicted positions over the next
    ``horizon`` steps stay nearest the target: the best of ``lookahead_scores``."""
    return lookahead_scores(vel, target_rel, others_rel, weight, horizon).argmax(-1)


def lookahead_scores(
    vel: Tensor,
    target_rel: Tensor,
    others_rel: Tensor,
    weight: float,
    horizon: int,
    target_vel: Tensor | None = None,
    own_pos: Tensor | None = None,
    arena: float | None = None,
) -> Tensor:
    """Each first action's score ``[E, N, 5]``: minus the cost of the best sequence of
    ``horizon`` actions that starts with it, the cost being how far the predicted positions stay
    from the target, with a collision penalty (model-predictive control with the env's own
    integrator, other agents assumed still). Positions are relative to the agent. Sequences are
    listed first action first, so the first best score (``argmax``) is the first action of the
    first best sequence.

    Why a sequence and not one step: the env integrates ``p' = p + v dt``, ``v' = (1 - damping) v
    + f dt``, so each kick moves the point where the agent would come to rest by exactly
    ``SENSITIVITY dt^2 / damping = 0.2``: an agent at rest can only stop on a 0.2 lattice, and a
    landmark within 0.1 of a lattice point is a matter of luck (about pi/4 per agent). Hovering
    off the lattice takes alternating kicks, which only a lookahead of several steps finds.

    The collision penalty is scored only for the pairs of agents ``within_reach`` (the others add
    exactly 0, so the plan is the same up to the rounding of the sum), so its cost follows the
    crowding, not N^2: at N = 100 in a grown world an agent has a few neighbours in reach, not 99.

    A moving target (``target_vel`` ``[E, N, 2]``, its velocity) is intercepted: each predicted
    position is scored against where the target will be at that step (it moves first, as in the
    env), and the resting point against the target's last predicted position with the agent's
    velocity taken relative to the target's (the plan ends matching its motion, not at rest).
    Given the agent's own position ``own_pos`` ``[E, N, 2]`` and the walls' ``arena``, the
    target's reflections at the walls are predicted too (``scenarios.drift``).
    """
    seqs = action_sequences(horizon, vel.dtype, vel.device)  # [S, H, 2]
    e, n = vel.shape[:2]
    s = seqs.shape[0]
    scored = weight > 0 and others_rel.shape[2] > 0
    near = (
        within_reach(vel, others_rel, horizon)
        if scored
        else others_rel.new_zeros(others_rel.shape[:3], dtype=torch.bool)
    )
    pairs = int(near.sum())  # one host sync per step (a reference, not a trainer)
    # Bound the largest tensors ([E, N, S, 2] and the [pairs, S, 2] gaps): envs in chunks.
    chunk = max(1, LOOKAHEAD_ELEMENTS // (n * s * 2 + pairs * s * 2 // e))
    if e > chunk:
        return torch.cat([
            lookahead_scores(vel[a : a + chunk], target_rel[a : a + chunk],
                             others_rel[a : a + chunk], weight, horizon,
                             None if target_vel is None else target_vel[a : a + chunk],
                             None if own_pos is None else own_pos[a : a + chunk], arena)
            for a in range(0, e, chunk)
        ])  # fmt: skip
    agent, other = near.reshape(e * n, -1).nonzero().unbind(1)  # the pairs, agent-major
    other_rel = others_rel.reshape(e * n, -1, 2)[agent, other].unsqueeze(1)  # [P, 1, 2]
    v = vel.unsqueeze(2).expand(e, n, s, 2)  # [E, N, S, 2]
    p = torch.zeros_like(v)
    cost = torch.zeros(v.shape[:3], dtype=vel.dtype, device=vel.device)  # [E, N, S]
    target = target_rel.unsqueeze(2)
    drift = None if target_vel is None else target_vel.unsqueeze(2)  # [E, N, 1, 2]
    for k in range(horizon):
        if drift is not None:
            target, drift = _drift_target(target, drift, own_pos, arena)
        p = p + v * DT
        v = (1.0 - DAMPING) * v + SENSITIVITY * DT * seqs[:, k]
        cost = cost + (p - target).norm(dim=-1)
        if pairs:
            gap = (p.reshape(e * n, s, 2)[agent] - other_rel).norm(dim=-1)  # [P, S]
            overlap = (2 * AGENT_SIZE - gap).clamp(min=0)
            penalty = torch.zeros(e * n, s, dtype=vel.dtype, device=vel.device)
            cost = cost + weight * penalty.index_add_(0, agent, overlap).reshape(e, n, s)
    # And where it would come to rest afterwards, so the plan does not trade the future away.
    relative = v if drift is None else v - drift
    cost = cost + ((p + relative * (DT / DAMPING)) - target).norm(dim=-1)
    # [E, N, first action, the rest of the sequence]: the best sequence for each first action.
    return -cost.view(e, n, N_ACTIONS, -1).amin(-1)


def _drift_target(
    target: Tensor, velocity: Tensor, own_pos: Tensor | None, arena: float | None
) -> tuple[Tensor, Tensor]:
    """A moving target ``[E, N, 1, 2]`` (relative to the agent) one step on, and its velocity:
    reflected at the walls of ``[-arena, arena]^2`` as the env's ``drift`` does, where the
    agent's own position ``[E, N, 2]`` and the arena are known (None: straight on)."""
    if own_pos is None or arena is None:
        return target + velocity * DT, velocity
    origin = own_pos.unsqueeze(2)
    moved, velocity = scenarios.drift(target + origin, velocity, DT, arena)  # elementwise
    return moved - origin, velocity


def oracle_scores(
    obs: Tensor,
    n_landmarks: int,
    view: View,
    weight: float,
    horizon: int,
    motion: bool = False,
    arena: float | None = None,
) -> Tensor:
    """The scripted oracle's score of each action ``[E, N, 5]`` (higher is better; its action is
    the ``argmax``) from observations ``[E, N, D]`` of ``n_landmarks`` landmarks seen through
    ``view``: each agent's landmark of the assignment it solves from its own observation
    (``assigned_landmarks``), then ``lookahead_scores`` toward it. ``motion``: the observations
    end with the landmarks' velocities (``env.observe_landmark_velocity``), and the plan
    intercepts its landmark (see ``lookahead_scores``); the assignment then matches agents to
    where the landmarks will be ``INTERCEPT_LEAD`` steps on."""
    n = obs.shape[1]
    slots = (
        n_landmarks if view.landmarks is None else view.landmarks,
        n - 1 if view.agents is None else view.agents,
    )
    # Slots past the real count (k > L, or k > N - 1) are zero padding, not entities.
    real = (min(slots[0], n_landmarks), min(slots[1], n - 1))
    vel, own_pos, land, others = parse_observation(obs, *slots)
    land, others = land[:, :, : real[0]], others[:, :, : real[1]]
    index_order = view.agents is None  # every other agent, by index
    shared = view == FULL_VIEW  # everyone sees everything: one problem per env
    moving = None
    if motion:  # the velocities after every other slot: [E, N, L, 2]
        moving = obs[..., obs.shape[-1] - 2 * slots[0] :].unflatten(-1, (slots[0], 2))
        moving = moving[:, :, : real[0]]
    aim = land if moving is None else land + moving * (INTERCEPT_LEAD * DT)
    slot = assigned_landmarks(aim, others, index_order, shared)[..., None, None]
    pick = slot.expand(-1, -1, 1, 2)
    target = land.gather(2, pick).squeeze(2)
    target_vel = None if moving is None else moving.gather(2, pick).squeeze(2)
    return lookahead_scores(vel, target, others, weight, horizon, target_vel, own_pos, arena)


INTERCEPT_LEAD = 2
"""Steps ahead at which moving landmarks are matched to agents (``oracle_scores``)."""


def within_reach(vel: Tensor, others_rel: Tensor, horizon: int) -> Tensor:
    """Which other agents ``[E, N, M]`` (bool) could come within touching distance of each agent
    over the next ``horizon`` predicted steps; the rest add exactly 0 to the collision penalty.

    Under the lookahead's integrator every speed is at most ``|v| + k SENSITIVITY DT`` after k
    kicks, so no predicted position is farther than ``DT (H |v| + SENSITIVITY DT H (H - 1) / 2)``
    from the agent (its reach), and another agent farther than reach + 2 x 0.15 cannot overlap
    it.
    """
    steps = horizon * vel.norm(dim=-1) + SENSITIVITY * DT * horizon * (horizon - 1) / 2
    reach = DT * steps + 2 * AGENT_SIZE  # [E, N]
    return others_rel.norm(dim=-1) < reach.unsqueeze(-1)


class ReferenceTrainer:
    """A ``Trainer`` (``spreadlab.algos.base``) for a policy that does not learn: one iteration
    of no env steps, then the usual evaluation and checkpoint."""

    steps_per_iteration = 0
    iterations = 1

    def __init__(self, env: BatchedEnv, cfg: RandomConfig | ScriptedConfig, seed: int) -> None:
        if env.config.continuous_actions:
            raise ValueError("env.continuous_actions must be false for the references (discrete)")
        self.cfg = cfg
        self.env_cfg = env.config
        self.iteration = 0

    @property
    def env_steps(self) -> int:
        return 0

    def iterate(self) -> dict[str, float]:
        self.iteration += 1
        return {}

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        if isinstance(self.cfg, ScriptedConfig):
            return self._scripted()
        rng = generator or torch.Generator().manual_seed(0)

        def act_randomly(obs: Tensor) -> tuple[Tensor, Tensor]:
            shape = obs.shape[:2]
            actions = torch.randint(0, N_ACTIONS, shape, generator=rng, device=rng.device)
            probs = torch.full((*shape, N_ACTIONS), 1.0 / N_ACTIONS, device=obs.device)
            return actions.to(obs.device), probs

        return act_randomly

    def _scripted(self) -> Policy:
        assert isinstance(self.cfg, ScriptedConfig)
        weight, horizon = self.cfg.collision_weight, self.cfg.horizon
        landmarks, view = self.env_cfg.num_landmarks, self.env_cfg.view
        motion = self.env_cfg.observe_landmark_velocity
        arena = self.env_cfg.arena

        @torch.no_grad()
        def act(obs: Tensor) -> tuple[Tensor, Tensor]:
            actions = oracle_scores(obs, landmarks, view, weight, horizon, motion, arena).argmax(-1)
            probs = torch.nn.functional.one_hot(actions, N_ACTIONS).to(obs.dtype)
            return actions, probs

        return act

    def parameters_finite(self) -> bool:
        return True

    def state_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration}

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """Nothing to load: the references do not learn."""

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])


def make_random(env: BatchedEnv, cfg: RandomConfig, env_steps: int, seed: int) -> ReferenceTrainer:
    return ReferenceTrainer(env, cfg, seed)


def make_scripted(
    env: BatchedEnv, cfg: ScriptedConfig, env_steps: int, seed: int
) -> ReferenceTrainer:
    return ReferenceTrainer(env, cfg, seed)
