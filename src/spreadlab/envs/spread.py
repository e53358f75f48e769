"""Batched simple_spread: mpe2's ``simple_spread_v3`` over ``[E, N, ...]`` tensors.

The physics, observation layout and reward follow mpe2 1.1.1 (``mpe2/_mpe_utils/core.py``,
``mpe2/_mpe_utils/simple_env.py`` and ``mpe2/simple_spread/simple_spread.py``) step for step, so
that from the same state and actions the numbers agree with the reference: to ~1e-7 in float64
over whole episodes, and to float32 rounding for a single transition. Over long, contact-heavy
episodes float32 drifts from the float64 reference (the contact force is stiff and amplifies
rounding), which is a property of float32 arithmetic, not of this port; see ``docs/env.md``.

The module has three layers:

* pure functions over tensors (``action_force``, ``contact_force``, ``integrate``, ``observe``,
  ``reward``, ``transition``) that hold no state and can be traced or compiled;
* ``EnvState``, everything that changes as the worlds step (physics, counters, observations and
  the scenarios' parts) as one value, with the operations that treat every field alike
  (``zero_counters``, ``where_done``, ``restore_state``);
* ``SpreadEnv``, which owns one ``EnvState``, the seeded generator and auto-reset, and checks
  its inputs.

The settings (``SpreadConfig``) and mpe2's constants live in the torch-free
``spreadlab.envs.config``; they are re-exported here.

Shapes: E = environments, N = agents, L = landmarks, D = observation size.
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from torch import Tensor

from spreadlab.common.compiling import Fallback, compiled_or_eager
from spreadlab.common.errors import TooLargeError
from spreadlab.envs import scenarios
from spreadlab.envs.config import (
    ACTION_DIRECTIONS,
    AGENT_SIZE,
    COMM_DIM,
    CONTACT_FORCE,
    CONTACT_MARGIN,
    DAMPING,
    DT,
    FULL_VIEW,
    MAX_SEED,
    N_ACTIONS,
    SENSITIVITY,
    SpreadConfig,
    View,
    _check_int,
)
from spreadlab.envs.scenarios import clamp_speed

log = logging.getLogger(__name__)

DTYPES = {"float32": torch.float32, "float64": torch.float64}
DEVICE_TYPES = ("cpu", "cuda", "mps")


class SpreadState(NamedTuple):
    """The physical state of E worlds. mpe2 keeps exactly this (agents' comm is always zero)."""

    agent_pos: Tensor  # [E, N, 2]
    agent_vel: Tensor  # [E, N, 2]
    landmark_pos: Tensor  # [E, L, 2]
    landmark_vel: Tensor | None = None  # [E, L, 2] where landmarks move (landmark_speed)


# ----------------------------------------------------------------------------- pure functions
#
# The functions below work in an "envs-last" layout: positions are [N, 2, E], landmarks [L, 2, E],
# so that every elementwise operation runs over E contiguous numbers. With E first and tiny
# trailing dimensions (N = 3, 2 coordinates) the same operations vectorize poorly and run much
# slower on CPU. ``SpreadEnv`` converts to and from the public [E, N, ...] layout once per step.


class Transition(NamedTuple):
    """What one physics step produces (before any auto-reset), envs-last."""

    agent_pos: Tensor  # [N, 2, E]
    agent_vel: Tensor  # [N, 2, E]
    obs: Tensor  # [E, N, D] (public layout, contiguous)
    reward: Tensor  # [E, N]
    collisions: Tensor  # [E] agent pairs in contact after the step
    landmark_dist: Tensor  # [N, L, E] agent-landmark distances after the step (the reward's)


def to_envs_last(x: Tensor) -> Tensor:
    """[E, K, 2] -> [K, 2, E] (contiguous)."""
    return x.permute(1, 2, 0).contiguous()


def to_envs_first(x: Tensor) -> Tensor:
    """[K, 2, E] -> [E, K, 2] (a view)."""
    return x.permute(2, 0, 1)


def action_force(
    actions: Tensor, continuous: bool, dtype: torch.dtype, accel: Tensor | None = None
) -> Tensor:
    """Control force of each agent, ``[N, 2, E]``, as ``SimpleEnv._set_action`` computes it.

    ``actions`` is ``[E, N]`` (discrete) or ``[E, N, 5]`` (continuous). Discrete: index into
    [no-op, -x, +x, -y, +y] times the sensitivity 5. Continuous: a vector ``a`` of 5 already
    clipped to [0, 1] gives ``(a[2] - a[1], a[4] - a[3])`` times 5 (``a[0]``, the no-op slot, is
    ignored, as in mpe2). ``accel`` ``[N, 1, 1]``: each agent's own sensitivity instead of 5
    (mpe2's ``agent.accel``).
    """
    if continuous:
        # The differences are taken in the actions' own precision, then widened, as mpe2 does
        # (``u[0] += a[2] - a[1]`` with a float32 ``a`` and a float64 ``u``).
        a = actions.permute(1, 2, 0)  # [N, 5, E]
        push = torch.stack((a[:, 2] - a[:, 1], a[:, 4] - a[:, 3]), dim=1)  # [N, 2, E]
        return push.to(dtype) * (SENSITIVITY if accel is None else accel)
    if accel is None:
        table = _direction_table(dtype, actions.device, SENSITIVITY)
        return table[actions.t()].permute(0, 2, 1)  # [N, E, 2] -> [N, 2, E]
    unit = _direction_table(dtype, actions.device, 1.0)
    return unit[actions.t()].permute(0, 2, 1) * accel


@functools.lru_cache(maxsize=16)
def _direction_table(dtype: torch.dtype, device: torch.device, scale: float) -> Tensor:
    """The five control forces ``[5, 2]``, built once per dtype and device (no copy per step)."""
    return torch.tensor(ACTION_DIRECTIONS, dtype=dtype, device=device) * scale


def pairwise(agent_pos: Tensor) -> tuple[Tensor, Tensor]:
    """``rel[i, j] = pos_j - pos_i`` ``[N, N, 2, E]`` and its length ``[N, N, E]``."""
    rel = agent_pos.unsqueeze(0) - agent_pos.unsqueeze(1)
    return rel, _norm(rel)


def _norm(rel: Tensor) -> Tensor:
    """Length over the coordinate axis (the one before E): ``[..., 2, E] -> [..., E]``."""
    dx, dy = rel.unbind(dim=-2)
    return torch.sqrt(dx * dx + dy * dy)


def contact_force(agent_pos: Tensor) -> Tensor:
    """Sum of the soft contact forces on each agent, ``[N, 2, E]`` (``World.get_collision_force``).

    For a pair a < b at distance d the force on a is ``100 * (pos_a - pos_b) / d * k * log(1 +
    exp(-(d - 0.3) / k))`` with margin k = 1e-3, and b gets its opposite, for every pair, touching
    or not (the softplus makes far pairs contribute ~0). Landmarks do not collide in simple_spread.
    Summed over the full N x N matrix: twice mpe2's pairs, but no scatter (a compiled step fuses
    it into one loop, and the sum's order is the same on every run, on CUDA too). The diagonal
    has zero offset; adding 1 to its distance avoids 0 / 0.
    """
    rel, dist = pairwise(agent_pos)  # rel[i, j] = pos_j - pos_i
    n = agent_pos.shape[0]
    eye = torch.eye(n, dtype=agent_pos.dtype, device=agent_pos.device).unsqueeze(-1)  # [N, N, 1]
    penetration = torch.nn.functional.softplus(-(dist - 2 * AGENT_SIZE) / CONTACT_MARGIN)
    magnitude = CONTACT_FORCE * CONTACT_MARGIN * penetration / (dist + eye)  # [N, N, E]
    return -(rel * magnitude.unsqueeze(2)).sum(dim=1)


def integrate(
    agent_pos: Tensor, agent_vel: Tensor, force: Tensor, max_speed: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """``World.integrate_state`` for unit mass, envs-last ``[N, 2, E]``.

    The position moves with the *old* velocity; then the velocity is damped, the force added,
    and (with ``max_speed`` ``[N, 1, 1]``) capped at each agent's top speed.
    """
    new_pos = agent_pos + agent_vel * DT
    new_vel = agent_vel * (1.0 - DAMPING) + force * DT
    if max_speed is not None:
        new_vel = clamp_speed(new_vel, max_speed)
    return new_pos, new_vel


def observe(
    agent_pos: Tensor,
    agent_vel: Tensor,
    landmark_rel: Tensor,
    agent_rel: Tensor,
    view: View = FULL_VIEW,
) -> Tensor:
    """Observations ``[E, N, D]``: ``[self_vel, self_pos, landmark_rel..., other_rel..., comm...]``.

    ``landmark_rel[i, l] = landmark_l - pos_i`` ``[N, L, 2, E]``; ``agent_rel`` from ``pairwise``.
    Other agents appear in index order without the observer; their comm is zero (silent agents).
    Under partial observability (``view``) only the k nearest of each, nearest first, zero-padded
    to k slots (``nearest``).
    """
    n, _, e = agent_pos.shape
    other_rel = off_diagonal(agent_rel)  # [N, N-1, 2, E]: for each i, every j != i in order
    if view.landmarks is not None:
        landmark_rel = nearest(landmark_rel, view.landmarks)
    if view.agents is not None:
        other_rel = nearest(other_rel, view.agents)
    comm = agent_pos.new_zeros(n, COMM_DIM * other_rel.shape[1], e)
    parts = (
        agent_vel,
        agent_pos,
        landmark_rel.reshape(n, -1, e),
        other_rel.reshape(n, -1, e),
        comm,
    )
    return torch.cat(parts, dim=1).permute(2, 0, 1).contiguous()


def nearest(rel: Tensor, k: int, carried: Tensor | None = None) -> Tensor:
    """The k nearest of M relative positions per agent, nearest first: ``[N, M, 2, E] ->
    [N, k, 2, E]``, zero slots where M < k (mpe2's ``padded_relative_positions``). With
    ``carried`` (``[N, M, 2, E]``, e.g. the entities' velocities) its entries come back instead,
    in the order of the nearest positions."""
    n, m, _, e = rel.shape
    keep = min(k, m)
    out = rel if carried is None else carried
    if keep:
        order = _norm(rel).topk(keep, dim=1, largest=False, sorted=True).indices  # [N, keep, E]
        out = out.gather(1, order.unsqueeze(2).expand(n, keep, 2, e))
    else:
        out = out[:, :0]
    if keep < k:
        out = torch.cat((out, out.new_zeros(n, k - keep, 2, e)), dim=1)
    return out


def observe_motion(
    agent_pos: Tensor, landmark_pos: Tensor, landmark_vel: Tensor, view: View = FULL_VIEW
) -> Tensor:
    """The landmarks' velocities as each agent sees them ``[E, N, 2k]`` (``observe_landmark_
    velocity``): every landmark's in index order, or under a k-nearest view those of the k
    landmarks its observation holds, in their slot order (zero slots where it holds none).
    Envs-last inputs: ``[N, 2, E]``, ``[L, 2, E]``, ``[L, 2, E]``."""
    n, e = agent_pos.shape[0], agent_pos.shape[2]
    vel = landmark_vel.unsqueeze(0).expand(n, *landmark_vel.shape)  # [N, L, 2, E]
    if view.landmarks is not None:
        vel = nearest(_landmark_rel(agent_pos, landmark_pos), view.landmarks, vel)
    return vel.reshape(n, -1, e).permute(2, 0, 1)


def off_diagonal(pairs: Tensor) -> Tensor:
    """``[N, N, ...] -> [N, N-1, ...]``: each row without its diagonal element, order kept.

    In row-major order the diagonal sits every N + 1 elements from the first: dropping the first
    element and viewing the rest as rows of N + 1 puts every remaining diagonal element last in
    its row. Views and one copy; no mask or index tensor (a boolean mask would make CUDA wait for
    the host on every step).
    """
    n = pairs.shape[0]
    rest = pairs.shape[2:]
    flat = pairs.reshape(n * n, *rest)[1:]
    return flat.reshape(n - 1, n + 1, *rest)[:, :n].reshape(n, n - 1, *rest)


def reward(landmark_dist: Tensor, agent_dist: Tensor, local_ratio: float) -> tuple[Tensor, Tensor]:
    """Per-agent reward ``[E, N]`` and the number of touching pairs ``[E]``.

    ``global = -sum_l min_i |pos_i - landmark_l|`` (``Scenario.global_reward``);
    ``local_i = -#{j != i : |pos_i - pos_j| < 0.3}`` (``Scenario.reward``, -1 per contact);
    ``reward_i = (1 - local_ratio) * global + local_ratio * local_i`` (``SimpleEnv``).
    ``landmark_dist`` is ``[N, L, E]``, ``agent_dist`` ``[N, N, E]``.
    """
    contacts = contacts_per_agent(agent_dist)  # [N, E]
    global_reward = -landmark_dist.amin(dim=0).sum(dim=0)  # [E]
    per_agent = global_reward * (1.0 - local_ratio) - contacts * local_ratio  # [N, E]
    return per_agent.t().contiguous(), contacts.sum(dim=0) / 2


def contacts_per_agent(agent_dist: Tensor) -> Tensor:
    """How many other agents each agent touches (``Scenario.is_collision``), ``[N, E]``.

    ``agent_dist`` is ``[N, N, E]``; touching means a distance below the sum of the sizes, 0.3.
    """
    # Every agent "touches" itself (its distance to itself is exactly 0): subtract that one.
    touching = agent_dist < 2 * AGENT_SIZE  # [N, N, E]
    return touching.sum(dim=1).to(agent_dist.dtype) - 1.0


def _landmark_rel(agent_pos: Tensor, landmark_pos: Tensor) -> Tensor:
    """``rel[i, l] = landmark_l - pos_i`` ``[N, L, 2, E]``."""
    return landmark_pos.unsqueeze(0) - agent_pos.unsqueeze(1)


def transition(
    agent_pos: Tensor,
    agent_vel: Tensor,
    landmark_pos: Tensor,
    force: Tensor,
    local_ratio: float,
    view: View = FULL_VIEW,
    max_speed: Tensor | None = None,
) -> Transition:
    """One world step (``World.step``), then the observation and reward of the new state.

    Inputs are envs-last: ``[N, 2, E]``, ``[N, 2, E]``, ``[L, 2, E]`` (the landmarks where they
    are after this step: they do not collide, so moving ones can be moved first) and the control
    ``force`` ``[N, 2, E]`` from ``action_force``; ``max_speed`` as ``integrate``.
    """
    total_force = force + contact_force(agent_pos)
    new_pos, new_vel = integrate(agent_pos, agent_vel, total_force, max_speed)
    landmark_rel = _landmark_rel(new_pos, landmark_pos)
    agent_rel, agent_dist = pairwise(new_pos)
    obs = observe(new_pos, new_vel, landmark_rel, agent_rel, view)
    landmark_dist = _norm(landmark_rel)
    per_agent, collisions = reward(landmark_dist, agent_dist, local_ratio)
    return Transition(new_pos, new_vel, obs, per_agent, collisions, landmark_dist)


def observe_state(
    agent_pos: Tensor, agent_vel: Tensor, landmark_pos: Tensor, view: View = FULL_VIEW
) -> Tensor:
    """Observations ``[E, N, D]`` of an envs-last state (after reset and ``set_state``)."""
    agent_rel, _ = pairwise(agent_pos)
    landmark_rel = _landmark_rel(agent_pos, landmark_pos)
    return observe(agent_pos, agent_vel, landmark_rel, agent_rel, view)


def sample_state(
    num_envs: int, cfg: SpreadConfig, generator: torch.Generator, dtype: torch.dtype
) -> tuple[Tensor, Tensor, Tensor]:
    """Positions uniform in [-a, a]^2 with a = ``cfg.arena`` (mpe2's ``Scenario.reset_world``
    draws [-1, 1]^2: a = 1, the default) and zero velocity, envs-last.

    Returns agent_pos ``[N, 2, E]``, agent_vel ``[N, 2, E]``, landmark_pos ``[L, 2, E]``.
    """
    device = generator.device
    n, num_l = cfg.n_agents, cfg.num_landmarks
    u = torch.rand((num_envs, n + num_l, 2), generator=generator, dtype=dtype, device=device)
    pos = to_envs_last(_spawn(u, cfg.arena))  # [N + L, 2, E]
    return (
        pos[:n].contiguous(),
        torch.zeros((n, 2, num_envs), dtype=dtype, device=device),
        pos[n:].contiguous(),
    )


def _spawn(u: Tensor, arena: float) -> Tensor:
    """Uniform draws in [0, 1) to positions in [-arena, arena) (exactly mpe2's at arena 1)."""
    pos = u * 2.0 - 1.0
    return pos if arena == 1.0 else pos * arena


# ----------------------------------------------------------------------------- the env's state


class EnvState(NamedTuple):
    """Everything about E worlds that changes as they step, as one value: what a checkpoint
    holds (with the generator), what a reset replaces and what ``SpreadEnv`` threads through each
    step. Envs-last where the physics reads it; the counters and observations in the public
    layout they are reported in. Scenario parts are None where their scenario is off. The field
    names are the keys of ``SpreadEnv.state_dict``, and ``ENV_AXIS`` says where each keeps E."""

    agent_pos: Tensor  # [N, 2, E]
    agent_vel: Tensor  # [N, 2, E]
    landmark_pos: Tensor  # [L, 2, E]
    steps: Tensor  # [E] int64, steps into the current episode
    episode_return: Tensor  # [E, N] rewards summed over the current episode
    obs: Tensor  # [E, N, D] what the last reset or step returned
    landmark_vel: Tensor | None = None  # [L, 2, E] (landmark_speed)
    hold: Tensor | None = None  # [L, E] int64 (delivery_hold): steps held in a row
    age: Tensor | None = None  # [L, E] int64 (delivery_hold): steps since each landmark spawned
    deliveries: Tensor | None = None  # [E] int64 (delivery_hold): served this episode
    delivery_steps: Tensor | None = None  # [E] int64 (delivery_hold): their ages when served
    action_queue: Tensor | None = None  # [d, E, N] or [d, E, N, 5] (action_delay), oldest first


ENV_AXIS = {"agent_pos": 2, "agent_vel": 2, "landmark_pos": 2, "steps": 0, "episode_return": 0,
            "obs": 0, "landmark_vel": 2, "hold": 1, "age": 1, "deliveries": 0,
            "delivery_steps": 0, "action_queue": 1}  # fmt: skip
"""The axis of each ``EnvState`` field that runs over the E envs (where a reset masks it)."""

COUNTERS = ("steps", "episode_return", "hold", "age", "deliveries", "delivery_steps",
            "action_queue")  # fmt: skip
"""The fields a new episode starts at zero; the others are drawn (the world) or observed."""


def state_fields(state: EnvState) -> dict[str, Tensor]:
    """The fields of ``state`` that exist (those of scenarios that are on), by name."""
    return {name: value for name, value in state._asdict().items() if value is not None}


def zero_counters(state: EnvState) -> EnvState:
    """``state`` with every counter (``COUNTERS``) at zero, each in its own dtype: the action
    queue stays in its actions' precision, and zero is the no-op action."""
    fields = state_fields(state)
    return state._replace(**{k: torch.zeros_like(fields[k]) for k in COUNTERS if k in fields})


def where_done(done: Tensor, new: EnvState, old: EnvState) -> EnvState:
    """``new`` in the envs where ``done`` ``[E]`` is true, ``old`` elsewhere: one
    ``torch.where`` per field, with ``done`` laid along that field's env axis (``ENV_AXIS``)."""
    merged = {}
    for name, value in state_fields(new).items():
        shape = [1] * value.dim()
        shape[ENV_AXIS[name]] = -1
        merged[name] = torch.where(done.view(shape), value, getattr(old, name))
    return old._replace(**merged)


def restore_state(saved: dict[str, Any], like: EnvState) -> EnvState:
    """The fields of ``like`` read back from ``saved`` (``SpreadEnv.state_dict``'s tensors), on
    ``like``'s device and in its dtypes (the action queue in the dtype it was saved in: the
    chosen actions' own), or a ValueError naming the first field whose shape differs, before
    anything is converted. Keys ``like`` has no field for (another config's) are not read."""
    fields = state_fields(like)
    for name, value in fields.items():
        got = saved.get(name)
        if not isinstance(got, Tensor) or got.shape != value.shape:
            shape = list(got.shape) if isinstance(got, Tensor) else None
            raise ValueError(f"env state {name}: expected shape {list(value.shape)}, got {shape}")
    return like._replace(
        **{
            name: saved[name]
            .to(value.device, saved[name].dtype if name == "action_queue" else value.dtype)
            .clone()
            for name, value in fields.items()
        }
    )


def check_memory(
    cfg: SpreadConfig, num_envs: int, device: torch.device, dtype: torch.dtype
) -> None:
    """A TooLargeError, before anything is allocated, where a single tensor of one step would not
    fit in the memory of ``device`` (the machine's RAM; a GPU's own): the observations
    ``[E, N, D]``, the agent pairs' offsets ``[N, N, 2, E]`` behind their distances, or the
    agent-landmark offsets ``[N, L, 2, E]``, all O(N^2 E) or O(N L E). A step holds several of
    them, so this refuses only what cannot run; without it torch fails in the middle of an
    allocation with its own message (or the machine starts to swap)."""
    n, num_l, e = cfg.n_agents, cfg.num_landmarks, num_envs
    elements, what = max(
        (e * n * cfg.obs_dim, "observations"),
        (n * n * 2 * e, "pairwise distances"),
        (n * num_l * 2 * e, "landmark distances"),
    )
    need = elements * dtype.itemsize
    total, holder = _total_memory(device)
    if total is not None and need > total:
        sizes = f"n_agents={n}" + ("" if cfg.n_landmarks is None else f", n_landmarks={num_l}")
        raise TooLargeError(
            f"{sizes} with num_envs={e} needs about {need / 1e9:,.0f} GB per step for its {what} "
            f"alone ({holder} has {total / 1e9:,.0f} GB); use fewer agents or envs"
        )


NETWORK_COPIES = 8
"""How many times a first layer is held while it trains, at most: the actor's and the critic's
weights, their gradients and the optimiser's two moments each."""


def check_network_inputs(cfg: SpreadConfig, hidden: int, device: torch.device) -> None:
    """A TooLargeError, before anything is allocated, where the networks' first layers alone
    could not fit: each is (inputs) x ``hidden`` floats, the inputs an agent's observation or,
    for a centralised critic, all of them (``state_dim``), held ``NETWORK_COPIES`` times. A huge
    ``n_landmarks`` is two inputs per landmark; without this, building such a network takes
    the machine's memory or minutes of initialisation before anything is said."""
    need = max(cfg.obs_dim, cfg.state_dim) * hidden * 4 * NETWORK_COPIES
    total, holder = _total_memory(device)
    if total is not None and need > total:
        sizes = f"n_agents={cfg.n_agents}, n_landmarks={cfg.num_landmarks}"
        raise TooLargeError(
            f"{sizes}: an agent observes {cfg.obs_dim:,} numbers (a centralised critic "
            f"{cfg.state_dim:,}), so the networks' first layers alone need about "
            f"{need / 1e9:,.0f} GB ({holder} has {total / 1e9:,.0f} GB); use fewer landmarks "
            "or agents, or a k-nearest view (env.num_landmark_neighbors)"
        )


def _total_memory(device: torch.device) -> tuple[int | None, str]:
    """Bytes of memory behind ``device`` (None where the system does not say) and its name."""
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory, "this GPU"
    try:  # CPU, and MPS, whose memory is the machine's
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows), or no such name
        return None, "this machine"
    return (total if total > 0 else None), "this machine"  # sysconf says -1 when it cannot tell


# ----------------------------------------------------------------------------- the env


def resolve_device(device: str | torch.device) -> torch.device:
    """A torch device from a name, or a ValueError saying what is allowed."""
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"device must be one of {', '.join(DEVICE_TYPES)} (optionally with an index, "
            f"e.g. cuda:0), got {device!r}"
        ) from None
    if resolved.type not in DEVICE_TYPES:
        raise ValueError(f"device must be one of {', '.join(DEVICE_TYPES)}, got {device!r}")
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} was asked for but CUDA is not available here")
    cuda_count = torch.cuda.device_count() if resolved.type == "cuda" else 0
    if resolved.type == "cuda" and resolved.index is not None and resolved.index >= cuda_count:
        raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    if resolved.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {device!r} was asked for but MPS is not available here")
    return resolved


def resolve_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """float32 or float64, by name or torch dtype, or a ValueError."""
    if isinstance(dtype, torch.dtype) and dtype in DTYPES.values():
        return dtype
    if isinstance(dtype, str) and dtype in DTYPES:
        return DTYPES[dtype]
    raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")


TransitionFn = Callable[[Tensor, Tensor, Tensor, Tensor, float, View, Tensor | None], Transition]


class BatchedEnv:
    """What every backend shares: settings, E, device and dtype, and the views a trainer reads
    (``global_state`` from ``observations``). Subclasses implement ``reset``, ``step``,
    ``steps``, ``observations``, ``set_state``, ``state`` and the checkpoints with the contract
    documented on ``SpreadEnv``."""

    def __init__(
        self,
        config: SpreadConfig | None,
        num_envs: int,
        device: str | torch.device,
        seed: int,
        dtype: str | torch.dtype,
    ) -> None:
        self.config = config if config is not None else SpreadConfig()
        if not isinstance(self.config, SpreadConfig):
            raise ValueError(f"config must be a SpreadConfig, got {type(config).__name__}")
        self.num_envs = _check_int("num_envs", num_envs, 1)
        self.seed = _check_int("seed", seed, 0, MAX_SEED)
        self.device = resolve_device(device)
        self.dtype = resolve_dtype(dtype)
        if self.device.type == "mps" and self.dtype == torch.float64:
            raise ValueError("dtype float64 is not supported on device mps; use float32")
        check_memory(self.config, self.num_envs, self.device, self.dtype)

    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    @property
    def obs_dim(self) -> int:
        return self.config.obs_dim

    @property
    def state_dim(self) -> int:
        return self.config.state_dim

    @property
    def n_actions(self) -> int:
        """Discrete: number of actions; continuous: length of the action vector (both 5)."""
        return N_ACTIONS

    @property
    def steps(self) -> Tensor:
        """Steps taken in each env's current episode, ``[E]`` int64 (a copy)."""
        raise NotImplementedError

    def observations(self) -> Tensor:
        """The current observations ``[E, N, D]`` (those the last reset or step returned)."""
        raise NotImplementedError

    @property
    def state(self) -> SpreadState:
        """Positions and velocities: ``agent_pos``, ``agent_vel`` ``[E, N, 2]``, ``landmark_pos``
        ``[E, L, 2]``."""
        raise NotImplementedError

    def global_state(self) -> Tensor:
        """What a centralized critic sees, ``[E, N * D]``: all observations concatenated (the
        same as mpe2's ``state()``)."""
        return self.observations().reshape(self.num_envs, self.config.state_dim)

    # What each backend implements (documented on SpreadEnv).

    def reset(self, seed: int | None = None) -> Tensor:
        raise NotImplementedError

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Tensor]]:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def load_state_dict(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Release what the env holds beyond its tensors (the pettingzoo backend's mpe2 envs);
        nothing to do for the batched env. The env is not stepped after it."""


class SpreadEnv(BatchedEnv):
    """E simple_spread worlds stepped at once, with auto-reset.

    ``step`` returns ``(obs [E, N, D], reward [E, N], terminated [E], truncated [E], info)``.
    Episodes end only by truncation, after exactly ``max_cycles`` steps; at that step the
    returned observation is the first of the next episode and ``info`` holds the finished
    episode's data (see ``step``). Same ``seed`` -> same episodes.

    Everything that changes is one ``EnvState``: each operation computes a new one and keeps it
    only once it is complete, so a step that raises (bad actions, a failed allocation) leaves the
    state as it was.
    """

    def __init__(
        self,
        config: SpreadConfig | None = None,
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dtype: str | torch.dtype = "float32",
        compile: bool = False,
        check_actions: bool = True,
    ) -> None:
        super().__init__(config, num_envs, device, seed, dtype)
        self.check_actions = bool(check_actions)
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(self.seed)
        self._transition: TransitionFn = (
            compiled_or_eager(transition, log, "the env", fullgraph=True) if compile
            else transition
        )  # fmt: skip
        cfg = self.config
        # Heterogeneous agents: per-agent acceleration and top speed, [N, 1, 1] (None: mpe2's).
        self._accel = self._per_agent(SENSITIVITY, cfg.accel_spread) if cfg.accel_spread else None
        self._max_speed = (
            self._per_agent(cfg.max_speed, cfg.speed_spread) if cfg.max_speed is not None else None
        )
        # While every env is at the same step (always, unless set_state said otherwise), the host
        # knows when episodes end and needs no device sync to find out.
        self._lockstep: int | None = 0
        self._state = self._new_episodes(self._blank())

    @property
    def compiled(self) -> bool:
        """Whether the transition runs through ``torch.compile`` (False after a fallback)."""
        return isinstance(self._transition, Fallback) and self._transition.compiled

    @property
    def state(self) -> SpreadState:
        """The current physical state, ``[E, N, 2]`` etc., with moving landmarks' velocities
        (views: clone before changing them)."""
        s = self._state
        return SpreadState(
            to_envs_first(s.agent_pos),
            to_envs_first(s.agent_vel),
            to_envs_first(s.landmark_pos),
            None if s.landmark_vel is None else to_envs_first(s.landmark_vel),
        )

    @property
    def landmark_vel(self) -> Tensor | None:
        """Moving landmarks' velocities ``[E, L, 2]`` (a view), or None where they stay put."""
        velocity = self._state.landmark_vel
        return None if velocity is None else to_envs_first(velocity)

    @property
    def steps(self) -> Tensor:
        """Steps taken in each env's current episode, ``[E]`` int64 (a copy)."""
        return self._state.steps.clone()

    def observations(self) -> Tensor:
        """The current observations ``[E, N, D]`` (those the last reset or step returned)."""
        return self._state.obs

    # -- API ----------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> Tensor:
        """Start new episodes in every env; with ``seed``, restart the generator first."""
        if seed is not None:
            self.seed = _check_int("seed", seed, 0, MAX_SEED)
            self._generator.manual_seed(self.seed)
        self._state = self._new_episodes(self._state)
        self._lockstep = 0
        return self._state.obs

    def reset_envs(self, mask: Tensor) -> Tensor:
        """Start new episodes in the envs where ``mask`` ``[E]`` (bool) is true, the others going
        on as they are; returns the observations of every env. Like the auto-reset, every env
        draws a new episode, so what the generator yields next does not depend on the mask."""
        mask = torch.as_tensor(mask, device=self.device)
        if mask.dtype != torch.bool or tuple(mask.shape) != (self.num_envs,):
            raise ValueError(
                f"mask must be a bool tensor of shape [{self.num_envs}], "
                f"got {mask.dtype} {list(mask.shape)}"
            )
        if bool(mask.all()):
            return self.reset()
        self._state = where_done(mask, self._new_episodes(self._state), self._state)
        steps = self._state.steps
        self._lockstep = int(steps[0]) if bool((steps == steps[0]).all()) else None
        return self._state.obs

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly where the env is (for checkpoints): every field
        of the state that exists (``EnvState``, under its own name), the lockstep counter (-1:
        none), the generator and the seed, as CPU tensors and ints."""
        return {
            **{name: value.cpu().clone() for name, value in state_fields(self._state).items()},
            "lockstep": -1 if self._lockstep is None else self._lockstep,
            "generator": self._generator.get_state().cpu(),
            "seed": self.seed,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved (same config, E and dtype), or raise ValueError."""
        restored = restore_state(state, self._state)
        lockstep = int(state["lockstep"])
        self._generator.set_state(state["generator"].to(self._generator.get_state().device))
        self._state = restored
        self._lockstep = None if lockstep < 0 else lockstep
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
        """Put every env into a given state (for tests and replays); returns the observations.
        ``set_state(*env.state)`` puts back what ``state`` read.

        ``steps`` is how far into its episode each env is (default 0: a fresh episode). Episode
        returns restart at zero, so with ``steps > 0`` the ``episode_return`` reported when that
        episode ends covers only the steps since ``set_state``; so do the scenarios' counters
        (deliveries, hold counts) and the action queue (no-ops). ``landmark_vel`` ``[E, L, 2]``
        sets moving landmarks' velocities (default: they keep theirs). The env copies the inputs.
        """
        checked = check_state(
            self.config, self.num_envs, agent_pos, agent_vel, landmark_pos, steps, self.dtype
        )
        velocity = self._check_landmark_vel(landmark_vel, checked[2])  # before anything changes
        # check_state copied the inputs, so the env never shares storage with the caller.
        pos, vel, landmarks = (
            to_envs_last(t.to(device=self.device, dtype=self.dtype)) for t in checked[:3]
        )
        steps_t = checked[3].to(self.device)
        state = zero_counters(self._state)._replace(
            agent_pos=pos, agent_vel=vel, landmark_pos=landmarks, steps=steps_t
        )
        if velocity is not None:
            state = state._replace(landmark_vel=to_envs_last(velocity.to(self.device, self.dtype)))
        self._state = state._replace(obs=self._observe(state))
        self._lockstep = int(steps_t[0]) if bool((steps_t == steps_t[0]).all()) else None
        return self._state.obs

    def _check_landmark_vel(self, landmark_vel: Tensor | None, landmarks: Tensor) -> Tensor | None:
        """``set_state``'s landmark velocities as a float64 CPU copy (None: keep the env's), and
        the positions of moving landmarks checked: ``drift`` reflects once per step at most, so
        a landmark must start inside the arena and move at most 1 unit per step."""
        if self._state.landmark_vel is None:
            if landmark_vel is not None:
                raise ValueError("landmark_vel needs moving landmarks (landmark_speed > 0)")
            return None
        arena = self.config.arena
        if landmarks.abs().max() > arena:
            raise ValueError(f"moving landmarks must lie inside [-{arena:g}, {arena:g}]^2")
        if landmark_vel is None:
            return None
        shape = (self.num_envs, self.config.num_landmarks, 2)
        vel = torch.as_tensor(landmark_vel).detach().to("cpu", torch.float64, copy=True)
        if tuple(vel.shape) != shape:
            raise ValueError(f"landmark_vel must have shape {list(shape)}, got {list(vel.shape)}")
        if not bool(torch.isfinite(vel).all()) or float(vel.norm(dim=-1).max()) * DT > 1.0:
            raise ValueError(f"landmark_vel must be finite and at most {1.0 / DT:g} long")
        return vel

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """Advance every env by one step.

        ``actions``: int ``[E, N]`` in 0..4, or (continuous) float ``[E, N, 5]`` clipped to [0, 1]
        exactly as mpe2's ``ClipOutOfBoundsWrapper`` clips (``np.clip`` to the Box bounds).

        ``info`` always holds, for envs whose episode ended at this step (``terminated |
        truncated``; elsewhere the values are those of the running episode):
        ``final_obs`` [E, N, D] the last observation of the episode, ``final_agent_pos``
        [E, N, 2], ``final_landmark_pos`` [E, L, 2], ``episode_return`` [E, N] (per-agent sums
        of rewards), ``episode_length`` [E], and ``collisions`` [E] (touching pairs after this
        step, for every env).

        The returned tensors are the env's own and must be treated as read-only: where no episode
        ended, ``obs`` is the same tensor as ``info["final_obs"]`` and the one behind
        ``observations()`` and ``global_state()``. Clone before changing them in place.
        """
        force, state = self._action_force(actions, self._state)
        if state.landmark_vel is not None:  # moving targets move with the agents
            moved, velocity = scenarios.drift(
                state.landmark_pos, state.landmark_vel, DT, self.config.arena
            )
            state = state._replace(landmark_pos=moved, landmark_vel=velocity)
        out = self._run_transition(state.agent_pos, state.agent_vel, state.landmark_pos, force)
        landmarks = state.landmark_pos  # where the reward saw them (before any respawn)
        reward, obs = out.reward, out.obs
        if self.config.delivery_hold is not None:
            state, reward, obs = self._deliver(state, out)
        if self.config.observe_landmark_velocity:
            obs = self._with_motion(obs, out.agent_pos, state)
        if self.config.obs_noise:
            obs = self._noisy(obs)
        state = state._replace(
            agent_pos=out.agent_pos,
            agent_vel=out.agent_vel,
            obs=obs,
            steps=state.steps + 1,
            episode_return=state.episode_return + reward,
        )
        if self._lockstep is not None:
            everyone = self._lockstep + 1 >= self.config.max_cycles
            truncated = torch.full((self.num_envs,), everyone, device=self.device)
        else:
            truncated = state.steps >= self.config.max_cycles
            everyone = False
        info = {
            "final_obs": obs,
            "final_agent_pos": to_envs_first(out.agent_pos),
            "final_landmark_pos": to_envs_first(landmarks),
            "episode_return": state.episode_return.clone(),
            "episode_length": state.steps.clone(),
            "collisions": out.collisions,
        }
        if state.deliveries is not None:
            info["deliveries"] = state.deliveries.clone()
        if state.delivery_steps is not None:
            info["delivery_steps"] = state.delivery_steps.clone()
        if everyone:
            state = self._new_episodes(state)
        elif self._lockstep is None and bool(truncated.any()):
            # Every env draws a new episode, so what the generator yields next does not depend
            # on which envs finished.
            state = where_done(truncated, self._new_episodes(state), state)
        self._state = state
        if self._lockstep is not None:
            self._lockstep = 0 if everyone else self._lockstep + 1
        return state.obs, reward, torch.zeros_like(truncated), truncated, info

    # -- internals ----------------------------------------------------------------------------

    def _run_transition(
        self, agent_pos: Tensor, agent_vel: Tensor, landmark_pos: Tensor, force: Tensor
    ) -> Transition:
        args = (agent_pos, agent_vel, landmark_pos, force, float(self.config.local_ratio),
                self.config.view, self._max_speed)  # fmt: skip
        return self._transition(*args)

    def _blank(self) -> EnvState:
        """A state of zeros: which fields this config has, with their shapes and dtypes."""
        cfg, e = self.config, self.num_envs
        n, num_l = cfg.n_agents, cfg.num_landmarks

        def zeros(*shape: int, dtype: torch.dtype = self.dtype) -> Tensor:
            return torch.zeros(shape, dtype=dtype, device=self.device)

        agents, landmarks = zeros(n, 2, e), zeros(num_l, 2, e)
        delivering = cfg.delivery_hold is not None
        # No-op actions: index 0, or a zero vector (continuous).
        action = (e, n, N_ACTIONS) if cfg.continuous_actions else (e, n)
        action_dtype = self.dtype if cfg.continuous_actions else torch.int64
        return EnvState(
            agent_pos=agents,
            agent_vel=agents,
            landmark_pos=landmarks,
            steps=zeros(e, dtype=torch.int64),
            episode_return=zeros(e, n),
            obs=zeros(e, n, cfg.obs_dim),
            landmark_vel=landmarks if cfg.landmark_speed else None,
            hold=zeros(num_l, e, dtype=torch.int64) if delivering else None,
            age=zeros(num_l, e, dtype=torch.int64) if delivering else None,
            deliveries=zeros(e, dtype=torch.int64) if delivering else None,
            delivery_steps=zeros(e, dtype=torch.int64) if delivering else None,
            action_queue=(
                zeros(cfg.action_delay, *action, dtype=action_dtype) if cfg.action_delay else None
            ),
        )

    def _new_episodes(self, like: EnvState) -> EnvState:
        """A new episode in every env: the world drawn (``sample_state``, then moving landmarks'
        velocities, so the generator draws no more than mpe2's reset unless landmarks move),
        the counters of ``like`` at zero, and the observation of it all."""
        pos, vel, landmarks = sample_state(self.num_envs, self.config, self._generator, self.dtype)
        state = zero_counters(like)._replace(agent_pos=pos, agent_vel=vel, landmark_pos=landmarks)
        speed = self.config.landmark_speed
        if speed:
            velocity = scenarios.sample_landmark_velocity(
                self.config.num_landmarks, self.num_envs, speed, self._generator, self.dtype
            )
            state = state._replace(landmark_vel=velocity)
        return state._replace(obs=self._observe(state))

    # -- scenarios (envs/scenarios.py) ----------------------------------------------------------

    def _per_agent(self, base: float, spread: float) -> Tensor:
        values = scenarios.agent_profile(self.config.n_agents, base, spread)
        return torch.tensor(values, dtype=self.dtype, device=self.device).view(-1, 1, 1)

    def _observe(self, state: EnvState) -> Tensor:
        obs = observe_state(state.agent_pos, state.agent_vel, state.landmark_pos, self.config.view)
        if self.config.observe_landmark_velocity:
            obs = self._with_motion(obs, state.agent_pos, state)
        return self._noisy(obs) if self.config.obs_noise else obs

    def _with_motion(self, obs: Tensor, agent_pos: Tensor, state: EnvState) -> Tensor:
        """``obs`` with the seen landmarks' velocities appended (``observe_motion``)."""
        assert state.landmark_vel is not None
        motion = observe_motion(agent_pos, state.landmark_pos, state.landmark_vel, self.config.view)
        return torch.cat((obs, motion), dim=-1)

    def _noisy(self, obs: Tensor) -> Tensor:
        observed = 4 + 2 * (self.config.observed_landmarks + self.config.observed_agents)
        return scenarios.add_noise(obs, self.config.obs_noise, observed, self._generator)

    def _deliver(self, state: EnvState, out: Transition) -> tuple[EnvState, Tensor, Tensor]:
        """Serve the landmarks held long enough (``scenarios.serve``): count and pay the
        deliveries, respawn those landmarks, and observe the world with them moved. Returns the
        state with the delivery counters and landmarks updated, the reward and the observation."""
        hold_steps, hold, age = self.config.delivery_hold, state.hold, state.age
        deliveries, delivery_steps = state.deliveries, state.delivery_steps
        assert hold_steps is not None and hold is not None and age is not None
        assert deliveries is not None and delivery_steps is not None
        age = age + 1
        hold, served = scenarios.serve(out.landmark_dist, hold, hold_steps)  # [L, E]
        count = served.sum(dim=0)  # [E]
        deliveries = deliveries + count
        delivery_steps = delivery_steps + (age * served).sum(dim=0)
        age = age.masked_fill(served, 0)
        # A fixed-size draw each step, so the generator's stream does not depend on who served.
        u = torch.rand(state.landmark_pos.shape, generator=self._generator, dtype=self.dtype,
                       device=self.device)  # fmt: skip
        spawned = _spawn(u, self.config.arena)
        landmarks = torch.where(served.unsqueeze(1), spawned, state.landmark_pos)
        reward = out.reward + (count.to(self.dtype) * self.config.delivery_reward).unsqueeze(1)
        obs = observe_state(out.agent_pos, out.agent_vel, landmarks, self.config.view)
        state = state._replace(landmark_pos=landmarks, hold=hold, age=age, deliveries=deliveries,
                               delivery_steps=delivery_steps)  # fmt: skip
        return state, reward, obs

    def _action_force(self, actions: Tensor, state: EnvState) -> tuple[Tensor, EnvState]:
        """The control force of checked ``actions`` (those chosen ``action_delay`` steps ago,
        with the state's queue moved on by one)."""
        checked = check_actions(
            actions, self.config, self.num_envs, self.device, check_values=self.check_actions
        )
        if state.action_queue is not None:
            checked, queue = scenarios.delay_actions(state.action_queue, checked)
            state = state._replace(action_queue=queue)
        force = action_force(checked, self.config.continuous_actions, self.dtype, self._accel)
        return force, state


def check_state(
    cfg: SpreadConfig,
    num_envs: int,
    agent_pos: Tensor,
    agent_vel: Tensor,
    landmark_pos: Tensor,
    steps: Tensor | int = 0,
    dtype: torch.dtype = torch.float64,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Validated copies of ``set_state`` inputs: float64 CPU ``[E, N, 2]``, ``[E, N, 2]``,
    ``[E, L, 2]`` (finite also in ``dtype``, the env's) and int64 ``steps`` ``[E]`` in
    0..max_cycles-1 (one integer for all envs, or one per env)."""
    e, n, num_l = num_envs, cfg.n_agents, cfg.num_landmarks
    out = []
    for name, value, shape in (
        ("agent_pos", agent_pos, (e, n, 2)),
        ("agent_vel", agent_vel, (e, n, 2)),
        ("landmark_pos", landmark_pos, (e, num_l, 2)),
    ):
        t = torch.as_tensor(value)
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {list(shape)}, got {list(t.shape)}")
        if not t.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
        t = t.detach().to(device="cpu", dtype=torch.float64, copy=True)
        if not bool(torch.isfinite(t.to(dtype)).all()):
            raise ValueError(f"{name} must be finite in {str(dtype).removeprefix('torch.')}")
        out.append(t)
    steps_t = torch.as_tensor(steps)
    if (
        steps_t.is_floating_point()
        or steps_t.dtype == torch.bool
        or steps_t.dim() > 1
        or steps_t.numel() not in (1, e)
    ):
        raise ValueError(f"steps must be an integer or an integer tensor of shape [{e}]")
    steps_t = steps_t.to("cpu", torch.int64).reshape(-1).expand(e).clone()
    if bool(((steps_t < 0) | (steps_t >= cfg.max_cycles)).any()):
        raise ValueError(f"steps must be in 0..{cfg.max_cycles - 1}")
    return out[0], out[1], out[2], steps_t


INTEGER_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


def check_actions(
    actions: Tensor,
    cfg: SpreadConfig,
    num_envs: int,
    device: torch.device,
    check_values: bool = True,
) -> Tensor:
    """Validated actions on ``device``: int64 ``[E, N]``, or float ``[E, N, 5]`` clipped to [0, 1].

    Discrete indices outside 0..4 are an error (never clamped or wrapped). Continuous values are
    clipped to [0, 1] exactly as mpe2's ``ClipOutOfBoundsWrapper`` does (``np.clip`` to the Box);
    NaN and infinities are errors. ``check_values=False`` skips the two value checks (one device
    sync each) for callers that produce valid actions by construction; shape and dtype are always
    checked. Without the checks a bad index is undefined behaviour: on CPU, -1 indexes the last
    action (a silent +y) and 5 raises IndexError; on CUDA it is a device-side assert that ends
    the process.
    """
    if not isinstance(actions, Tensor):
        actions = torch.as_tensor(actions)
    # Actions are data to the env: no autograd graph may ride into its state.
    actions = actions.detach()
    if actions.device != device:
        actions = actions.to(device)
    if cfg.continuous_actions:
        shape: tuple[int, ...] = (num_envs, cfg.n_agents, N_ACTIONS)
        if tuple(actions.shape) != shape:
            raise ValueError(
                f"actions must have shape {list(shape)} (continuous), got {list(actions.shape)}"
            )
        if not actions.is_floating_point():
            raise ValueError(
                f"actions must be a floating-point tensor (continuous), got {actions.dtype}"
            )
        if check_values and not bool(torch.isfinite(actions).all()):
            bad = "NaN" if bool(torch.isnan(actions).any()) else "an infinite value"
            raise ValueError(
                f"actions must be finite, got {bad} (continuous actions lie in [0, 1]; finite "
                "values outside it are clipped)"
            )
        return actions.clamp(0.0, 1.0)
    shape = (num_envs, cfg.n_agents)
    if tuple(actions.shape) != shape:
        raise ValueError(f"actions must have shape {list(shape)}, got {list(actions.shape)}")
    if actions.dtype not in INTEGER_DTYPES:
        raise ValueError(f"actions must be an integer tensor (int64), got {actions.dtype}")
    if check_values:
        low, high = torch.aminmax(actions)
        if int(low) < 0 or int(high) >= N_ACTIONS:
            raise ValueError(
                f"actions must be in 0..{N_ACTIONS - 1}, got values in {int(low)}..{int(high)}"
            )
    return actions.long()


__all__ = [
    "BatchedEnv",
    "EnvState",
    "SpreadConfig",
    "SpreadEnv",
    "SpreadState",
    "Transition",
    "View",
    "action_force",
    "check_actions",
    "check_memory",
    "check_state",
    "contact_force",
    "contacts_per_agent",
    "integrate",
    "nearest",
    "observe",
    "observe_motion",
    "observe_state",
    "off_diagonal",
    "pairwise",
    "restore_state",
    "reward",
    "sample_state",
    "state_fields",
    "transition",
    "where_done",
    "zero_counters",
]
