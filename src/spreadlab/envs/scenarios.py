"""Scenarios past simple_spread: moving targets, deliveries, noisy views, delayed actions and
heterogeneous agents.

Each is a ``SpreadConfig`` option, off by default (so the default task stays mpe2's, number for
number); ``SpreadEnv`` applies them around the physics ``transition``. The functions here are
pure and work in the env's envs-last layout (``[N, 2, E]``, ``[L, 2, E]``):

* moving targets (``landmark_speed``): each landmark drifts in a straight line at a set speed
  (random heading per episode) and bounces off the walls of the spawn square, [-1, 1]^2 unless
  ``world_size``/``scale_world`` grow it (``drift``);
* deliveries (``delivery_hold``): a landmark with an agent within ``DELIVERY_RADIUS`` for h steps
  in a row is served: it counts as a delivery, pays ``delivery_reward`` to every agent and
  respawns uniformly in the arena (``serve``);
* observation noise (``obs_noise``): Gaussian noise of that standard deviation on every observed
  position and velocity, fresh at each step (``add_noise``);
* action delay (``action_delay``): the action applied at step t is the one chosen at t - d; the
  first d steps of an episode apply no-ops (``delay_actions``);
* heterogeneous agents (``accel_spread``, ``max_speed``, ``speed_spread``): per-agent
  acceleration (mpe2's ``accel``) and top speed (mpe2's ``max_speed``), evenly spread from the
  first agent to the last (``agent_profile``, ``clamp_speed``). These two mpe2 supports, and the
  pettingzoo backend sets them on its agents.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

DELIVERY_RADIUS = 0.1
"""An agent holds a landmark within this distance: the radius of the success metric (DELTA)."""


def agent_profile(n: int, base: float, spread: float) -> list[float]:
    """Per-agent values evenly spaced over ``base * (1 - spread) .. base * (1 + spread)``, agent
    0 lowest; one agent gets ``base``. ``spread`` 0: every agent the same."""
    if n == 1 or spread == 0:
        return [base] * n
    return [base * (1.0 + spread * (2.0 * i / (n - 1) - 1.0)) for i in range(n)]


def clamp_speed(vel: Tensor, max_speed: Tensor) -> Tensor:
    """mpe2's speed limit (``World.integrate_state``): a velocity ``[N, 2, E]`` faster than its
    agent's ``max_speed`` ``[N, 1, 1]`` is scaled down to it, direction kept."""
    dx, dy = vel.unbind(dim=1)
    speed = torch.sqrt(dx * dx + dy * dy).unsqueeze(1)  # [N, 1, E]
    return torch.where(speed > max_speed, vel / speed * max_speed, vel)


def sample_landmark_velocity(
    num_landmarks: int, num_envs: int, speed: float, generator: torch.Generator, dtype: torch.dtype
) -> Tensor:
    """Velocities ``[L, 2, E]`` of length ``speed`` with uniform random headings."""
    angle = torch.rand(
        (num_landmarks, num_envs), generator=generator, dtype=dtype, device=generator.device
    )
    angle = angle * (2.0 * math.pi)
    return torch.stack((torch.cos(angle), torch.sin(angle)), dim=1) * speed


def drift(
    landmark_pos: Tensor, landmark_vel: Tensor, dt: float, arena: float = 1.0
) -> tuple[Tensor, Tensor]:
    """Landmarks after one step of straight-line motion ``[L, 2, E]``, reflected at the walls of
    the square ``[-arena, arena]^2`` (a landmark that would leave at ``x > arena`` lands at
    ``2 arena - x`` with that velocity component reversed). Moves of at most ``2 arena`` per
    step need one reflection at most."""
    pos = landmark_pos + landmark_vel * dt
    high, low = pos > arena, pos < -arena
    pos = torch.where(high, 2 * arena - pos, torch.where(low, -2 * arena - pos, pos))
    vel = torch.where(high | low, -landmark_vel, landmark_vel)
    return pos, vel


def serve(
    landmark_dist: Tensor, hold: Tensor, hold_steps: int, radius: float = DELIVERY_RADIUS
) -> tuple[Tensor, Tensor]:
    """The delivery rule for one step: ``landmark_dist`` ``[N, L, E]`` after the step and the
    steps each landmark has been held so far ``[L, E]``. Returns the new hold counts and which
    landmarks are served now ``[L, E]`` (held ``hold_steps`` steps in a row; their count restarts
    at 0). A step without an agent within ``radius`` resets the count."""
    held = landmark_dist.amin(dim=0) < radius  # [L, E]
    count = torch.where(held, hold + 1, torch.zeros_like(hold))
    served = count >= hold_steps
    return count.masked_fill(served, 0), served


def add_noise(obs: Tensor, std: float, observed: int, generator: torch.Generator) -> Tensor:
    """``obs`` ``[E, N, D]`` with Gaussian noise of ``std`` on its first ``observed`` entries
    (velocity, position, landmarks, other agents); the comm slots, always zero, stay zero."""
    noise = torch.randn(
        (*obs.shape[:2], observed), generator=generator, dtype=obs.dtype, device=obs.device
    )
    noisy = obs.clone()
    noisy[..., :observed] += noise * std
    return noisy


def delay_actions(queue: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """One step of an action delay: the action to apply now, the oldest in ``queue``
    ``[d, E, N]`` or ``[d, E, N, 5]`` (chosen d steps ago; zeros, the no-op, at the start of an
    episode), and the queue with ``actions`` ``[E, N, ...]`` appended. The queue takes the
    actions' dtype, so continuous actions keep their own precision (as mpe2)."""
    if actions.dtype != queue.dtype:
        queue = queue.to(actions.dtype)
    return queue[0], torch.cat((queue[1:], actions.unsqueeze(0)), dim=0)


__all__ = [
    "DELIVERY_RADIUS",
    "add_noise",
    "agent_profile",
    "clamp_speed",
    "delay_actions",
    "drift",
    "sample_landmark_velocity",
    "serve",
]
