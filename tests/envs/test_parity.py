"""Parity of SpreadEnv with mpe2 simple_spread_v3 (the reference): whole episodes, single steps.

Float64 must match to 1e-6 at every step of whole free-running episodes: mpe2 computes in float64
and only rounds observations to float32, so what is left is that rounding (~2e-7). Float32 cannot
promise that over long contact-heavy episodes (the stiff contact force amplifies rounding, see
docs/env.md); we test whole episodes at N=3 to 1e-4 and single re-synced transitions to 1e-5 at
every N.
"""

from __future__ import annotations

import itertools

import pytest

from spreadlab.envs.parity import compare_episode
from spreadlab.envs.spread import SpreadConfig

AGENT_COUNTS = [1, 2, 3, 5, 10]
LOCAL_RATIOS = [0.0, 0.5, 1.0]


@pytest.mark.parametrize(
    ("n_agents", "local_ratio", "continuous"),
    list(itertools.product(AGENT_COUNTS, LOCAL_RATIOS, [False, True])),
)
def test_float64_whole_episodes_match_mpe2(n_agents, local_ratio, continuous):
    cfg = SpreadConfig(n_agents=n_agents, local_ratio=local_ratio, continuous_actions=continuous)
    contacts = 0.0
    for seed in range(3):
        gap = compare_episode(cfg, seed, "float64")
        assert gap.obs < 1e-6, f"seed {seed}: observation gap {gap.obs:.2e}"
        assert gap.reward < 1e-6, f"seed {seed}: reward gap {gap.reward:.2e}"
        assert gap.state < 1e-6, f"seed {seed}: global state gap {gap.state:.2e}"
        contacts += gap.contacts
    if n_agents >= 5:
        # Crowded worlds must actually exercise the contact force, or the test proves little.
        assert contacts > 0


@pytest.mark.parametrize(
    ("local_ratio", "continuous"), list(itertools.product(LOCAL_RATIOS, [False, True]))
)
def test_float32_whole_episodes_match_mpe2_at_three_agents(local_ratio, continuous):
    cfg = SpreadConfig(n_agents=3, local_ratio=local_ratio, continuous_actions=continuous)
    for seed in range(5):
        gap = compare_episode(cfg, seed, "float32")
        assert max(gap.obs, gap.reward, gap.state) < 1e-4, f"seed {seed}: {gap}"


@pytest.mark.parametrize(
    ("n_agents", "continuous"), list(itertools.product(AGENT_COUNTS, [False, True]))
)
def test_float32_single_transitions_match_mpe2(n_agents, continuous):
    cfg = SpreadConfig(n_agents=n_agents, continuous_actions=continuous)
    for seed in range(3):
        gap = compare_episode(cfg, seed, "float32", resync=True)
        assert max(gap.obs, gap.reward, gap.state) < 1e-5, f"seed {seed}: {gap}"


def test_episode_length_follows_max_cycles():
    # compare_episode asserts both envs end after exactly max_cycles steps, not one later.
    for max_cycles in (1, 7):
        compare_episode(SpreadConfig(n_agents=2, max_cycles=max_cycles), 0, "float64")


def test_compiled_env_matches_mpe2():
    cfg = SpreadConfig(n_agents=3)
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64", compile=True)
        assert gap.compiled, "the compiled path fell back to eager"
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


@pytest.mark.parametrize(
    ("n_agents", "n_landmarks", "local_ratio"),
    [(2, 4, 0.5), (3, 1, 0.3), (1, 3, 1.0), (4, 2, 0.0), (5, 8, 0.5)],
)
@pytest.mark.parametrize("continuous", [False, True])
def test_float64_other_landmark_counts_match_mpe2(n_agents, n_landmarks, local_ratio, continuous):
    cfg = SpreadConfig(
        n_agents=n_agents,
        n_landmarks=n_landmarks,
        local_ratio=local_ratio,
        continuous_actions=continuous,
    )
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64")
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


@pytest.mark.parametrize("n_agents", [1, 3, 5])
def test_continuous_actions_outside_the_box_are_clipped_like_mpe2(n_agents):
    # Actions in [-0.5, 1.5]: about half of all values lie outside [0, 1] and get clipped.
    cfg = SpreadConfig(n_agents=n_agents, continuous_actions=True)
    for seed in range(3):
        gap = compare_episode(cfg, seed, "float64", spill=0.5)
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


@pytest.mark.parametrize(
    ("n_agents", "n_landmarks", "landmark_k", "agent_k"),
    [(5, None, 2, 3), (3, None, 5, 4), (6, 8, 3, None), (4, None, None, 1), (1, 2, 1, 2)],
)
def test_float64_partial_observability_matches_mpe2(n_agents, n_landmarks, landmark_k, agent_k):
    # The k nearest, nearest first, zero-padded where fewer exist (k > L, k > N - 1 included).
    cfg = SpreadConfig(
        n_agents=n_agents,
        n_landmarks=n_landmarks,
        num_landmark_neighbors=landmark_k,
        num_agent_neighbors=agent_k,
    )
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64")
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


def test_compiled_partial_observability_matches_mpe2():
    cfg = SpreadConfig(n_agents=5, num_landmark_neighbors=2, num_agent_neighbors=6)
    gap = compare_episode(cfg, 0, "float64", compile=True)
    assert gap.compiled, "the compiled path fell back to eager"
    assert max(gap.obs, gap.reward, gap.state) < 1e-6, gap


@pytest.mark.parametrize(
    ("n_agents", "accel_spread", "max_speed", "speed_spread", "continuous"),
    [(3, 0.5, None, 0.0, False), (5, 0.0, 0.6, 0.5, False), (4, 0.8, 0.9, 0.3, True),
     (1, 0.5, 0.5, 0.9, False)],
)  # fmt: skip
def test_float64_heterogeneous_agents_match_mpe2(
    n_agents, accel_spread, max_speed, speed_spread, continuous
):
    # mpe2's per-agent accel and max_speed, set on its agents; top speeds of 0.3-0.9 bind often
    # (an agent under full thrust reaches 2).
    cfg = SpreadConfig(n_agents=n_agents, accel_spread=accel_spread, max_speed=max_speed,
                       speed_spread=speed_spread, continuous_actions=continuous)  # fmt: skip
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64")
        assert max(gap.obs, gap.reward, gap.state) < 1e-6, f"seed {seed}: {gap}"


def test_compiled_heterogeneous_agents_match_mpe2():
    cfg = SpreadConfig(n_agents=4, accel_spread=0.5, max_speed=0.7, speed_spread=0.4)
    gap = compare_episode(cfg, 0, "float64", compile=True)
    assert gap.compiled, "the compiled path fell back to eager"
    assert max(gap.obs, gap.reward, gap.state) < 1e-6, gap


@pytest.mark.parametrize(
    ("n_agents", "world"),
    [(3, {"world_size": 2.5}), (12, {"scale_world": True}), (24, {"scale_world": True})],
)
def test_float64_grown_worlds_match_mpe2(n_agents, world):
    """Worlds grown by world_size or scale_world: the physics, observations and rewards still
    mpe2's, from mpe2's own (grown) spawn, over whole episodes."""
    cfg = SpreadConfig(n_agents=n_agents, **world)
    for seed in range(2):
        gap = compare_episode(cfg, seed, "float64")
        assert gap.obs < 1e-6 and gap.reward < 1e-6 and gap.state < 1e-6, gap
