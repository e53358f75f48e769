"""Evaluation metrics for coverage tasks.

Every number in a report comes from here, for every algorithm alike. Each metric is defined
where it is computed (``compute_metrics`` and its helpers); the paper's equation numbers are given
where one exists.
Inputs are recorded evaluation episodes (``Episodes``), as numpy arrays, so the same code scores a
live rollout, a saved ``eval/`` file, or another machine's run.

Conventions: ``positions[e, t]`` is the state *after* step t + 1 of episode e (the state its reward
``rewards[e, t]`` was paid for), so ``positions[:, -1]`` is the final step; times are counted in
steps from 1. No reward is rescaled: returns are sums of the env's per-agent rewards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special
from scipy.optimize import linear_sum_assignment

from spreadlab.envs.config import AGENT_SIZE, N_ACTIONS

DELTA = 0.1
"""Default coverage radius: an agent covers a landmark closer than this (paper Eq. 24)."""
FAR_RADIUS = 0.5
"""A failed episode is ``far`` when an agent ends farther than this from every landmark."""
VISITATION_RANGE = 2.0
"""The visitation histogram covers [-2 a, 2 a]^2 for a world of half-width a (reset draws from
[-a, a]^2; a = 1 in mpe2's world)."""
VISITATION_BINS = 40
FAILURE_CLASSES = ("far", "contention", "indecision")


@dataclass(frozen=True)
class Episodes:
    """E recorded episodes of T steps with N agents and L landmarks."""

    agent_pos: np.ndarray  # [E, T, N, 2] after each step
    landmark_pos: np.ndarray  # [E, L, 2] fixed within an episode, or [E, T, L, 2] after each step
    rewards: np.ndarray  # [E, T, N] per-agent rewards, as the env paid them
    actions: np.ndarray  # [E, T, N] int (discrete) — or [E, T, N, 5] float (continuous)
    probs: np.ndarray | None = None  # [E, T, N, 5] action probabilities of a discrete policy
    deliveries: np.ndarray | None = None  # [E] landmarks served (delivery scenario)
    delivery_steps: np.ndarray | None = None  # [E] summed steps from spawn to delivery

    def __post_init__(self) -> None:
        if self.agent_pos.ndim != 4 or self.agent_pos.shape[-1] != 2:
            raise ValueError(f"agent_pos must be [E, T, N, 2], got {self.agent_pos.shape}")
        e, t, n, _ = self.agent_pos.shape
        lm = self.landmark_pos
        if not ((lm.ndim == 3 and lm.shape[0] == e) or (lm.ndim == 4 and lm.shape[:2] == (e, t))):
            raise ValueError(
                f"landmark_pos must be [{e}, L, 2] or [{e}, {t}, L, 2], got {lm.shape}"
            )
        for name in ("deliveries", "delivery_steps"):
            value = getattr(self, name)
            if value is not None and value.shape != (e,):
                raise ValueError(f"{name} must be [{e}], got {value.shape}")
        if self.rewards.shape != (e, t, n):
            raise ValueError(f"rewards must be [{e}, {t}, {n}], got {self.rewards.shape}")
        if self.actions.shape[:3] != (e, t, n):
            raise ValueError(f"actions must start with [{e}, {t}, {n}], got {self.actions.shape}")
        if self.probs is not None and self.probs.shape != (e, t, n, N_ACTIONS):
            raise ValueError(f"probs must be [{e}, {t}, {n}, 5], got {self.probs.shape}")

    @property
    def num_episodes(self) -> int:
        return int(self.agent_pos.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.agent_pos.shape[2])

    @property
    def n_landmarks(self) -> int:
        return int(self.landmark_pos.shape[-2])

    @property
    def landmark_track(self) -> np.ndarray:
        """Landmark positions after each step, ``[E, T, L, 2]`` (a broadcast view if fixed)."""
        if self.landmark_pos.ndim == 4:
            return self.landmark_pos
        e, t = self.agent_pos.shape[:2]
        return np.broadcast_to(self.landmark_pos[:, None], (e, t, *self.landmark_pos.shape[1:]))

    def first(self, count: int) -> Episodes:
        """The first ``count`` episodes (views, no copy)."""
        return Episodes(
            agent_pos=self.agent_pos[:count],
            landmark_pos=self.landmark_pos[:count],
            rewards=self.rewards[:count],
            actions=self.actions[:count],
            probs=None if self.probs is None else self.probs[:count],
            deliveries=None if self.deliveries is None else self.deliveries[:count],
            delivery_steps=None if self.delivery_steps is None else self.delivery_steps[:count],
        )


@dataclass(frozen=True)
class EpisodeMetrics:
    """Per-episode values (arrays of length E) and the pooled histograms."""

    team_return: np.ndarray
    agent_return: np.ndarray
    success: np.ndarray
    success_any: np.ndarray
    coverage: np.ndarray
    occupied: np.ndarray
    time_to_success: np.ndarray  # NaN where the episode never succeeded
    collisions: np.ndarray
    inter_agent_distance: np.ndarray  # NaN for N = 1
    failure: np.ndarray  # "" for successful episodes, else one of FAILURE_CLASSES
    action_hist: np.ndarray  # [N, 5] counts (discrete actions only; zeros otherwise)
    visitation: np.ndarray  # [bins, bins] counts of agent positions, x then y
    entropy: np.ndarray | None = None  # nats, mean over the episode's steps and agents
    top1_prob: np.ndarray | None = None
    deliveries: np.ndarray | None = None  # landmarks served per episode (delivery scenario)
    delivery_steps: np.ndarray | None = None  # their summed steps from spawn to delivery
    delta: float = DELTA

    def summary(self) -> dict[str, float]:
        """Each metric's name (as the training log and comparisons report it) mapped to its mean
        over episodes.

        ``time_to_success`` is the mean over successful-at-any-step episodes (NaN if none);
        ``failure/<class>`` is the fraction of *failed* episodes in each class.
        """
        out = {
            "team_return": _mean(self.team_return),
            "agent_return": _mean(self.agent_return),
            "success": _mean(self.success),
            "success_any": _mean(self.success_any),
            "coverage": _mean(self.coverage),
            "occupied": _mean(self.occupied),
            "time_to_success": _nanmean(self.time_to_success),
            "collisions": _mean(self.collisions),
            "inter_agent_distance": _nanmean(self.inter_agent_distance),
            "episodes": float(len(self.success)),
        }
        if self.entropy is not None and self.top1_prob is not None:
            out["entropy"] = _mean(self.entropy)
            out["top1_prob"] = _mean(self.top1_prob)
        if self.deliveries is not None and self.delivery_steps is not None:
            out["deliveries"] = _mean(self.deliveries)
            total = float(self.deliveries.sum())
            # Pooled over every delivery of every episode (NaN if none happened).
            out["time_per_delivery"] = (
                float(self.delivery_steps.sum()) / total if total else math.nan
            )
        failed = self.failure[self.failure != ""]
        for name in FAILURE_CLASSES:
            out[f"failure/{name}"] = float(np.mean(failed == name)) if failed.size else 0.0
        return out


def landmark_distances(agent_pos: np.ndarray, landmark_pos: np.ndarray) -> np.ndarray:
    """``d[..., i, l] = |agent_i - landmark_l|`` for ``agent_pos [..., N, 2]``, ``landmark_pos
    [..., L, 2]`` (broadcast over the leading axes)."""
    diff = agent_pos[..., :, None, :] - landmark_pos[..., None, :, :]
    return np.sqrt(np.sum(diff * diff, axis=-1))


def max_matching(covers: np.ndarray) -> int:
    """Size of a maximum one-to-one matching of agents to landmarks in a boolean ``[N, L]``
    "agent i covers landmark l" matrix (paper Eq. 18's coordination score, before dividing by L).

    A minimum-cost assignment with cost 0 for a covering pair and 1 otherwise maximises the
    number of cost-0 pairs, which is the maximum matching (scipy's Hungarian solver).
    """
    if not covers.any():
        return 0
    rows, cols = linear_sum_assignment(~covers)
    return int(covers[rows, cols].sum())


def coverage_at(dist: np.ndarray, delta: float = DELTA) -> float:
    """Maximum matching within ``delta`` divided by L, for one state's ``[N, L]`` distances."""
    return max_matching(dist < delta) / dist.shape[1]


def is_success(dist: np.ndarray, delta: float = DELTA) -> bool:
    """Paper Eq. 24: every landmark matched to its own agent within ``delta`` (``[N, L]``)."""
    covers = dist < delta
    # Cheap necessary conditions first: each landmark has some agent, and enough agents exist.
    if dist.shape[0] < dist.shape[1] or not covers.any(axis=0).all():
        return False
    return max_matching(covers) == dist.shape[1]


def classify_failure(dist: np.ndarray, delta: float = DELTA, far: float = FAR_RADIUS) -> str:
    """One class for a failed final state ``[N, L]``, checked in this order:

    * ``far``: some agent ends farther than ``far`` from every landmark (it never joined in);
    * ``contention``: two agents are at the same landmark — nearest to it and within ``far`` —
      while some landmark is uncovered (no agent within ``delta``): they went for one target;
    * ``indecision``: otherwise — the agents are spread over distinct landmarks and near them, yet
      at least one is not inside ``delta`` at the end (it hovers or oscillates without settling).
    """
    if (dist.min(axis=1) > far).any():
        return "far"
    nearest = dist.argmin(axis=1)  # [N]
    shared = np.unique(nearest).size < nearest.size
    uncovered = not (dist < delta).any(axis=0).all()
    if shared and uncovered:
        return "contention"
    return "indecision"


def compute_metrics(
    episodes: Episodes, delta: float = DELTA, far: float = FAR_RADIUS, arena: float = 1.0
) -> EpisodeMetrics:
    """Every metric for each episode, plus pooled action and position histograms (positions
    over ``[-VISITATION_RANGE * arena, VISITATION_RANGE * arena]^2``)."""
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    e_count, t_count, n, _ = episodes.agent_pos.shape
    dist = landmark_distances(episodes.agent_pos, episodes.landmark_track)  # [E, T, N, L]
    success = np.zeros(e_count, dtype=bool)
    success_any = np.zeros(e_count, dtype=bool)
    coverage = np.zeros(e_count)
    time_to_success = np.full(e_count, np.nan)
    failure = np.full(e_count, "", dtype=object)
    for e in range(e_count):
        final = dist[e, -1]
        coverage[e] = coverage_at(final, delta)
        success[e] = is_success(final, delta)
        for t in range(t_count):
            if is_success(dist[e, t], delta):
                success_any[e] = True
                time_to_success[e] = t + 1
                break
        if not success[e]:
            failure[e] = classify_failure(final, delta, far)
    occupied = (dist[:, -1] < delta).any(axis=1).mean(axis=1)  # [E]

    team_return = episodes.rewards.sum(axis=(1, 2))
    pair_dist = _pair_distances(episodes.agent_pos)  # [E, T, P]
    collisions = (pair_dist < 2 * AGENT_SIZE).sum(axis=(1, 2)).astype(float)
    inter = pair_dist.mean(axis=(1, 2)) if pair_dist.shape[-1] else np.full(e_count, np.nan)

    entropy = top1 = None
    if episodes.probs is not None:
        entropy = special.entr(episodes.probs).sum(axis=-1).mean(axis=(1, 2))
        top1 = episodes.probs.max(axis=-1).mean(axis=(1, 2))

    action_hist = np.zeros((n, N_ACTIONS), dtype=np.int64)
    if episodes.actions.ndim == 3:
        for i in range(n):
            action_hist[i] = np.bincount(
                episodes.actions[:, :, i].reshape(-1).astype(np.int64), minlength=N_ACTIONS
            )[:N_ACTIONS]
    visitation, _, _ = np.histogram2d(
        episodes.agent_pos[..., 0].reshape(-1),
        episodes.agent_pos[..., 1].reshape(-1),
        bins=VISITATION_BINS,
        range=[[-VISITATION_RANGE * arena, VISITATION_RANGE * arena]] * 2,
    )
    return EpisodeMetrics(
        team_return=team_return,
        agent_return=team_return / n,
        success=success,
        success_any=success_any,
        coverage=coverage,
        occupied=occupied,
        time_to_success=time_to_success,
        collisions=collisions,
        inter_agent_distance=inter,
        failure=failure.astype(str),
        action_hist=action_hist,
        visitation=visitation,
        entropy=entropy,
        top1_prob=top1,
        deliveries=episodes.deliveries,
        delivery_steps=episodes.delivery_steps,
        delta=delta,
    )


def _pair_distances(agent_pos: np.ndarray) -> np.ndarray:
    """Distances of the N(N-1)/2 agent pairs, ``[E, T, P]``."""
    n = agent_pos.shape[2]
    first, second = np.triu_indices(n, k=1)
    diff = agent_pos[:, :, first] - agent_pos[:, :, second]
    return np.sqrt(np.sum(diff * diff, axis=-1))


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if values.size else math.nan


def _nanmean(values: np.ndarray) -> float:
    finite = values[~np.isnan(values)]
    return float(finite.mean()) if finite.size else math.nan
