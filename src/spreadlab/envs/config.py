"""The settings of simple_spread and mpe2's world constants, without torch.

Everything here is plain Python, so code that only reads settings or constants (configuration
files, the evaluation metrics, a command line that has not chosen a device yet) imports it without
loading torch. ``spreadlab.envs.spread`` re-exports every name.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any, NamedTuple

# World constants of mpe2: core.World.__init__, simple_spread.Scenario.make_world and
# SimpleEnv._set_action.
DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
AGENT_SIZE = 0.15
LANDMARK_SIZE = 0.05
"""simple_spread's landmark radius (drawing only; coverage uses its own threshold)."""
SENSITIVITY = 5.0
COMM_DIM = 2
N_ACTIONS = 5
# Discrete action -> unit direction: [no-op, -x, +x, -y, +y] (SimpleEnv._set_action).
ACTION_DIRECTIONS = ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
MAX_SEED = 2**63 - 1
"""The largest seed: torch.Generator.manual_seed takes a signed 64-bit integer."""


@dataclass(frozen=True)
class SpreadConfig:
    """Settings of one simple_spread task (the same for every env in a batch)."""

    n_agents: int = 3
    """Number of agents N (any N >= 1)."""
    n_landmarks: int | None = None
    """Number of landmarks L; None means L = N, as in mpe2."""
    local_ratio: float = 0.5
    """Weight of the local (collision) reward; the global (coverage) reward gets 1 - local_ratio."""
    max_cycles: int = 25
    """Steps per episode; an episode is truncated after exactly this many steps, as in mpe2."""
    continuous_actions: bool = False
    """False: actions are int64 indices in 0..4; True: float vectors of 5 in [0, 1] (mpe2's Box)."""
    num_landmark_neighbors: int | None = None
    """Partial observability: each agent sees its k nearest landmarks (nearest first, zero slots
    where fewer exist), mpe2's option of the same name; None: every landmark, in index order."""
    num_agent_neighbors: int | None = None
    """Partial observability: each agent sees its k nearest other agents (and their comm),
    nearest first, zero-padded, as mpe2; None: every other agent, in index order. With both set
    the observation size does not depend on N, so one policy runs at any N."""
    world_size: float = 1.0
    """Half-width of the square agents and landmarks spawn in (mpe2: 1, i.e. [-1, 1]^2)."""
    scale_world: bool = False
    """Grow the spawn square with N: half-width world_size x sqrt(N / 3), so every agent has the
    area it has at N = 3 (the agents keep their size, speed and reward)."""
    # Scenarios past simple_spread (``envs/scenarios.py``); the defaults leave mpe2's task as is.
    landmark_speed: float = 0.0
    """Moving targets: landmarks drift at this speed (world units per second; an agent's top
    speed is 2) on a random heading each episode, bouncing off the arena's walls. 0: fixed."""
    observe_landmark_velocity: bool = False
    """With moving landmarks: each observation also holds the velocity of every landmark it
    sees (appended after the comm slots, in the landmarks' slot order), so a policy without
    memory can plan against their motion. False: mpe2's layout."""
    delivery_hold: int | None = None
    """Deliveries: a landmark held (an agent within 0.1) for this many steps in a row is served
    and respawns elsewhere; None: landmarks stay for the whole episode."""
    delivery_reward: float = 1.0
    """Paid to every agent for each delivery (with delivery_hold)."""
    obs_noise: float = 0.0
    """Standard deviation of Gaussian noise on every observed position and velocity."""
    action_delay: int = 0
    """The action applied at step t is the one chosen at t - d (no-ops for the first d steps)."""
    accel_spread: float = 0.0
    """Heterogeneous agents: accelerations (mpe2's accel, 5 by default) evenly spread over
    5 * (1 - s) .. 5 * (1 + s) from agent 0 to agent N-1; s in [0, 1)."""
    max_speed: float | None = None
    """A top speed for every agent (mpe2's max_speed; None: no limit, as simple_spread)."""
    speed_spread: float = 0.0
    """Heterogeneous agents: top speeds spread over max_speed * (1 -+ s), as accel_spread."""

    def __post_init__(self) -> None:
        _check_int("n_agents", self.n_agents, 1)
        if self.n_landmarks is not None:
            _check_int("n_landmarks", self.n_landmarks, 1)
        for name in ("num_landmark_neighbors", "num_agent_neighbors"):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), 1)
        _check_int("max_cycles", self.max_cycles, 1)
        if _check_number("world_size", self.world_size) <= 0:
            raise ValueError(f"world_size must be > 0, got {self.world_size!r}")
        if not isinstance(self.scale_world, bool):
            raise ValueError(f"scale_world must be true or false, got {self.scale_world!r}")
        if isinstance(self.local_ratio, bool) or not isinstance(self.local_ratio, (int, float)):
            raise ValueError(f"local_ratio must be a number in [0, 1], got {self.local_ratio!r}")
        if not 0.0 <= float(self.local_ratio) <= 1.0:
            raise ValueError(f"local_ratio must be in [0, 1], got {self.local_ratio!r}")
        if not isinstance(self.continuous_actions, bool):
            raise ValueError(
                f"continuous_actions must be true or false, got {self.continuous_actions!r}"
            )
        # At most 1 unit per step, so a drifting landmark needs one reflection at most.
        _check_number("landmark_speed", self.landmark_speed, 0.0, 1.0 / DT)
        if self.landmark_speed * DT > 2 * self.arena:  # drift reflects once per step at most
            raise ValueError(
                f"landmark_speed must be <= {2 * self.arena / DT:g} in a world of half-width "
                f"{self.arena:g} (one wall per step), got {self.landmark_speed!r}"
            )
        if not isinstance(self.observe_landmark_velocity, bool):
            raise ValueError(
                "observe_landmark_velocity must be true or false, got "
                f"{self.observe_landmark_velocity!r}"
            )
        if self.observe_landmark_velocity and not self.landmark_speed:
            raise ValueError(
                "observe_landmark_velocity needs moving landmarks (landmark_speed > 0)"
            )
        if self.delivery_hold is not None:
            _check_int("delivery_hold", self.delivery_hold, 1)
        _check_number("delivery_reward", self.delivery_reward)
        _check_number("obs_noise", self.obs_noise, 0.0)
        _check_int("action_delay", self.action_delay, 0)
        _check_number("accel_spread", self.accel_spread, 0.0, 1.0, below_max=True)
        if self.max_speed is not None and _check_number("max_speed", self.max_speed) <= 0:
            raise ValueError(f"max_speed must be > 0, got {self.max_speed!r}")
        _check_number("speed_spread", self.speed_spread, 0.0, 1.0, below_max=True)
        if self.speed_spread and self.max_speed is None:
            raise ValueError("speed_spread spreads max_speed: set max_speed too")

    @property
    def scenarios(self) -> list[str]:
        """The scenario options set away from simple_spread (names of ``SpreadConfig`` fields)."""
        defaults = SpreadConfig()
        names = ("landmark_speed", "observe_landmark_velocity", "delivery_hold", "obs_noise",
                 "action_delay", "accel_spread", "max_speed")  # fmt: skip
        return [n for n in names if getattr(self, n) != getattr(defaults, n)]

    @property
    def arena(self) -> float:
        """Half-width of the spawn square: ``world_size``, times sqrt(N / 3) with
        ``scale_world``. Moving landmarks bounce off its walls; deliveries respawn inside it."""
        return arena(self.n_agents, self.world_size, self.scale_world)

    @property
    def num_landmarks(self) -> int:
        """L, with the default (L = N) resolved."""
        return self.n_agents if self.n_landmarks is None else self.n_landmarks

    @property
    def view(self) -> View:
        """How many landmarks and other agents an observation holds (None: all)."""
        return View(self.num_landmark_neighbors, self.num_agent_neighbors)

    @property
    def observed_landmarks(self) -> int:
        """Landmark slots per observation: k, or L under full observability."""
        k = self.num_landmark_neighbors
        return self.num_landmarks if k is None else k

    @property
    def observed_agents(self) -> int:
        """Other-agent slots per observation: k, or N - 1 under full observability."""
        k = self.num_agent_neighbors
        return self.n_agents - 1 if k is None else k

    @property
    def obs_dim(self) -> int:
        """D = vel 2 + pos 2 + landmarks 2L + other agents 2(N-1) + their (silent) comm 2(N-1),
        with k slots instead of L or N - 1 under partial observability; then the landmarks'
        velocities 2L (or 2k) with ``observe_landmark_velocity``."""
        motion = 2 * self.observed_landmarks if self.observe_landmark_velocity else 0
        return 4 + 2 * self.observed_landmarks + (2 + COMM_DIM) * self.observed_agents + motion

    @property
    def state_dim(self) -> int:
        """Size of the global state: all agents' observations, concatenated (mpe2's ``state()``)."""
        return self.n_agents * self.obs_dim


def arena(n_agents: int, world_size: float = 1.0, scale_world: bool = False) -> float:
    """Half-width of the spawn square of N agents: ``world_size``, times sqrt(N / 3) when
    ``scale_world`` (``SpreadConfig.arena``; also for readers of saved configs)."""
    return world_size * math.sqrt(n_agents / 3) if scale_world else world_size


VIEW_MARGIN = 1.6
"""Figures and renders show [-1.6 a, 1.6 a]^2 for a world of half-width a (agents leave the
spawn square while they spread out)."""


def _check_int(name: str, value: Any, minimum: int, maximum: int | None = None) -> int:
    """``value`` as a Python int in [minimum, maximum], or a ValueError naming ``name``.

    Accepts anything integer-like (numpy integers too), never bools or floats."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if number < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {number}")
    if maximum is not None and number > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {number}")
    return number


def _check_number(
    name: str,
    value: Any,
    minimum: float | None = None,
    maximum: float | None = None,
    below_max: bool = False,
) -> float:
    """``value`` as a finite float in [minimum, maximum] (``below_max``: below it), or a
    ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    if maximum is not None and (value >= maximum if below_max else value > maximum):
        raise ValueError(f"{name} must be {'<' if below_max else '<='} {maximum}, got {value!r}")
    return float(value)


class View(NamedTuple):
    """What an observation holds: the k nearest landmarks and other agents (None: all)."""

    landmarks: int | None = None
    agents: int | None = None


FULL_VIEW = View()


__all__ = [
    "ACTION_DIRECTIONS",
    "AGENT_SIZE",
    "COMM_DIM",
    "CONTACT_FORCE",
    "CONTACT_MARGIN",
    "DAMPING",
    "DT",
    "FULL_VIEW",
    "LANDMARK_SIZE",
    "MAX_SEED",
    "N_ACTIONS",
    "SENSITIVITY",
    "VIEW_MARGIN",
    "SpreadConfig",
    "View",
    "arena",
]
