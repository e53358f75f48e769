"""Metrics on hand-built states: each expected value is worked out by hand in the comments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spreadlab.eval.metrics import (
    Episodes,
    classify_failure,
    compute_metrics,
    coverage_at,
    is_success,
    landmark_distances,
    max_matching,
)

LANDMARKS = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def dist(agents) -> np.ndarray:
    return landmark_distances(np.asarray(agents, dtype=float), LANDMARKS)


def episodes_from(positions, rewards=None, actions=None, probs=None, landmarks=LANDMARKS):
    """Episodes from a list of per-step agent positions ([T][N][2]) of one episode."""
    pos = np.asarray(positions, dtype=float)[None]  # [1, T, N, 2]
    _, t, n, _ = pos.shape
    return Episodes(
        agent_pos=pos,
        landmark_pos=np.asarray(landmarks, dtype=float)[None],
        rewards=np.zeros((1, t, n)) if rewards is None else np.asarray(rewards, float)[None],
        actions=np.zeros((1, t, n), dtype=np.int64)
        if actions is None
        else np.asarray(actions)[None],
        probs=None if probs is None else np.asarray(probs, dtype=float)[None],
    )


def test_success_needs_a_one_to_one_matching():
    on_each = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    assert is_success(dist(on_each)) and coverage_at(dist(on_each)) == 1.0
    # Two agents on landmark 0, none on landmark 2: every landmark "has an agent" fails.
    doubled = [[0.0, 0.0], [0.05, 0.0], [1.0, 0.0]]
    assert not is_success(dist(doubled))
    assert coverage_at(dist(doubled)) == pytest.approx(2 / 3)


def test_matching_is_maximum_not_greedy():
    # Landmarks 0.12 apart: agent 0 sits within 0.1 of both, agent 1 only of landmark 0.
    landmarks = np.array([[0.0, 0.0], [0.12, 0.0]])
    agents = np.array([[0.06, 0.0], [-0.05, 0.0]])
    covers = landmark_distances(agents, landmarks) < 0.1
    assert covers.tolist() == [[True, True], [True, False]]
    # Greedy (agent 0 -> landmark 0) would leave landmark 1 alone; the maximum matching is
    # agent 0 -> landmark 1, agent 1 -> landmark 0.
    assert max_matching(covers) == 2
    assert is_success(landmark_distances(agents, landmarks))


def test_a_miss_by_a_hair_is_a_miss():
    just_out = [[0.1001, 0.0], [1.0, 0.0], [0.0, 1.0]]
    just_in = [[0.0999, 0.0], [1.0, 0.0], [0.0, 1.0]]
    exactly = [[0.1, 0.0], [1.0, 0.0], [0.0, 1.0]]  # "closer than delta": 0.1 is not < 0.1
    assert not is_success(dist(just_out)) and coverage_at(dist(just_out)) == pytest.approx(2 / 3)
    assert is_success(dist(just_in))
    assert not is_success(dist(exactly))
    assert is_success(dist(just_out), delta=0.11)


def test_failure_classes():
    # Contention: agents 0 and 1 both nearest to landmark 0, landmark 2 uncovered.
    assert classify_failure(dist([[0.0, 0.0], [0.2, 0.0], [1.0, 0.0]])) == "contention"
    # Far: agent 2 is 1.5+ away from every landmark; it wins over contention, which its
    # nearest landmark (shared with agent 0) would otherwise suggest.
    assert classify_failure(dist([[0.0, 0.0], [1.0, 0.0], [-1.5, 2.5]])) == "far"
    assert classify_failure(dist([[0.0, 0.0], [1.0, 0.0], [-2.0, -0.2]])) == "far"
    # Indecision: spread over distinct landmarks, agent 2 hovering 0.15 from landmark 2.
    assert classify_failure(dist([[0.0, 0.0], [1.0, 0.0], [0.0, 1.15]])) == "indecision"


def test_episode_metrics_by_hand():
    # Three steps, two agents, landmarks (0, 0) and (1, 0).
    landmarks = [[0.0, 0.0], [1.0, 0.0]]
    positions = [
        [[0.5, 0.0], [0.7, 0.0]],  # pair distance 0.2 (touching), no landmark covered
        [[0.05, 0.0], [0.95, 0.0]],  # both covered: success from step 2
        [[0.0, 0.0], [0.6, 0.0]],  # agent 1 left: final step fails
    ]
    rewards = [[-1.0, -2.0], [-0.5, -0.5], [-0.25, -0.25]]
    actions = [[0, 1], [2, 2], [4, 4]]
    probs = np.full((3, 2, 5), 0.2)  # uniform policy: entropy ln 5, top-1 probability 0.2
    m = compute_metrics(episodes_from(positions, rewards, actions, probs, landmarks))
    s = m.summary()
    assert s["team_return"] == pytest.approx(-4.5) and s["agent_return"] == pytest.approx(-2.25)
    assert s["success"] == 0.0 and s["success_any"] == 1.0 and s["time_to_success"] == 2.0
    assert s["coverage"] == 0.5 and s["occupied"] == 0.5
    assert s["collisions"] == 1.0  # only step 1 has the pair closer than 0.3
    assert s["inter_agent_distance"] == pytest.approx((0.2 + 0.9 + 0.6) / 3)
    assert s["entropy"] == pytest.approx(math.log(5)) and s["top1_prob"] == pytest.approx(0.2)
    assert m.action_hist.tolist() == [[1, 0, 1, 0, 1], [0, 1, 1, 0, 1]]
    assert m.visitation.sum() == 6
    # A greedy policy's zeros add nothing (0 log 0 = 0), not NaN: half the steps certain.
    probs[:, 0] = [1.0, 0.0, 0.0, 0.0, 0.0]
    certain = compute_metrics(episodes_from(positions, rewards, actions, probs, landmarks))
    assert certain.summary()["entropy"] == pytest.approx(math.log(5) / 2)
    # Agent 1 ends 0.4 from landmark 1, nearest to it, nobody shares: indecision.
    assert m.failure.tolist() == ["indecision"] and s["failure/indecision"] == 1.0


def test_summary_over_several_episodes():
    landmarks = np.array([[[0.0, 0.0]], [[0.0, 0.0]], [[0.0, 0.0]], [[0.0, 0.0]]])
    final = np.array([0.0, 0.05, 0.3, 2.0])  # x of the single agent at the single step
    pos = np.zeros((4, 1, 1, 2))
    pos[:, 0, 0, 0] = final
    eps = Episodes(pos, landmarks, np.zeros((4, 1, 1)), np.zeros((4, 1, 1), dtype=np.int64))
    s = compute_metrics(eps).summary()
    assert s["success"] == 0.5 and s["episodes"] == 4.0
    assert math.isnan(s["inter_agent_distance"])  # one agent: no pairs
    # Of the two failures, 0.3 is near (indecision) and 2.0 is far.
    assert s["failure/indecision"] == 0.5 and s["failure/far"] == 0.5


def test_more_landmarks_than_agents_never_succeeds():
    one_agent_two_landmarks = landmark_distances(
        np.array([[0.0, 0.0]]), np.array([[0.0, 0.0], [0.05, 0.0]])
    )
    assert not is_success(one_agent_two_landmarks)
    assert coverage_at(one_agent_two_landmarks) == 0.5


def test_malformed_episodes_are_rejected():
    with pytest.raises(ValueError, match="rewards must be"):
        Episodes(np.zeros((1, 2, 3, 2)), np.zeros((1, 3, 2)), np.zeros((1, 2)), np.zeros((1, 2, 3)))
    with pytest.raises(ValueError, match="delta must be > 0"):
        compute_metrics(episodes_from([[[0.0, 0.0]]], landmarks=[[0.0, 0.0]]), delta=0.0)
