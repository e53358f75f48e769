"""SpreadEnv behaviour: hand-computed physics and reward, auto-reset, seeds, batching, bad input."""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

import spreadlab
from spreadlab.envs import spread
from spreadlab.envs.spread import SpreadConfig, SpreadEnv, SpreadState


def one_env(**cfg) -> SpreadEnv:
    return SpreadEnv(SpreadConfig(**cfg), num_envs=1, dtype="float64")


def put(env: SpreadEnv, agents, landmarks, vel=None) -> torch.Tensor:
    pos = torch.tensor([agents], dtype=torch.float64)
    vel = torch.zeros_like(pos) if vel is None else torch.tensor([vel], dtype=torch.float64)
    return env.set_state(pos, vel, torch.tensor([landmarks], dtype=torch.float64))


# ----------------------------------------------------------------------------- hand-computed


def test_one_agent_moves_with_the_old_velocity_then_accelerates():
    env = one_env(n_agents=1, local_ratio=0.0)
    put(env, [[0.0, 0.0]], [[1.0, 0.0]])
    push_right = torch.tensor([[2]])
    obs, reward, *_ = env.step(push_right)
    # Step 1: position moves with the old (zero) velocity; velocity = 5 * dt = 0.5.
    assert obs[0, 0].tolist() == pytest.approx([0.5, 0.0, 0.0, 0.0, 1.0, 0.0])
    assert reward.item() == pytest.approx(-1.0)
    obs, reward, *_ = env.step(push_right)
    # Step 2: x = 0.05; velocity = 0.5 * 0.75 + 0.5 = 0.875; reward = -|1 - 0.05|.
    assert obs[0, 0].tolist() == pytest.approx([0.875, 0.0, 0.05, 0.0, 0.95, 0.0])
    assert reward.item() == pytest.approx(-0.95)


def test_each_discrete_action_pushes_its_own_way():
    expected = {0: (0, 0), 1: (-0.5, 0), 2: (0.5, 0), 3: (0, -0.5), 4: (0, 0.5)}
    for action, vel in expected.items():
        env = one_env(n_agents=1)
        put(env, [[0.0, 0.0]], [[0.5, 0.5]])
        obs, *_ = env.step(torch.tensor([[action]]))
        assert obs[0, 0, :2].tolist() == pytest.approx(list(vel)), action


def test_continuous_push_is_the_difference_of_opposite_slots():
    env = one_env(n_agents=1, continuous_actions=True)
    put(env, [[0.0, 0.0]], [[0.5, 0.5]])
    obs, *_ = env.step(torch.tensor([[[0.9, 0.25, 0.75, 1.0, 0.5]]]))
    # (a2 - a1, a4 - a3) * 5 * dt = (0.5, -0.5) * 0.5; slot 0 (no-op) is ignored.
    assert obs[0, 0, :2].tolist() == pytest.approx([0.25, -0.25])


def test_continuous_actions_are_clipped_to_the_box_like_mpe2():
    env = one_env(n_agents=1, continuous_actions=True)
    put(env, [[0.0, 0.0]], [[0.5, 0.5]])
    wild, *_ = env.step(torch.tensor([[[3.0, -2.0, 7.0, 0.5, -9.0]]]))
    put(env, [[0.0, 0.0]], [[0.5, 0.5]])
    clipped, *_ = env.step(torch.tensor([[[1.0, 0.0, 1.0, 0.5, 0.0]]]))
    torch.testing.assert_close(wild, clipped, rtol=0, atol=0)


def test_contact_force_between_overlapping_agents():
    env = one_env(n_agents=2, local_ratio=1.0)
    put(env, [[0.0, 0.0], [0.2, 0.0]], [[0.0, 1.0], [1.0, 1.0]])
    obs, reward, *_, info = env.step(torch.zeros((1, 2), dtype=torch.int64))
    # Penetration 0.1 with margin k = 1e-3: force = 100 * k * softplus(0.1 / k) ~= 10, pushing
    # the agents apart; velocity change = force * dt = 1.0.
    expected = 100 * 1e-3 * torch.nn.functional.softplus(torch.tensor(100.0, dtype=torch.float64))
    assert obs[0, 0, 0].item() == pytest.approx(-expected.item() * 0.1)
    assert obs[0, 1, 0].item() == pytest.approx(expected.item() * 0.1)
    # Still touching after the step (positions moved with zero velocity): -1 each, local only.
    assert reward[0].tolist() == [-1.0, -1.0]
    assert info["collisions"].item() == 1


def test_global_reward_counts_the_closest_agent_per_landmark():
    env = one_env(n_agents=2, local_ratio=0.0)
    # Both landmarks are closest to agent 0 (distances 0.3 and 0.4); agent 1 is far away.
    put(env, [[0.0, 0.0], [5.0, 5.0]], [[0.3, 0.0], [0.0, 0.4]])
    _, reward, *_ = env.step(torch.zeros((1, 2), dtype=torch.int64))
    assert reward[0].tolist() == pytest.approx([-0.7, -0.7])


def test_observation_layout():
    env = one_env(n_agents=3, n_landmarks=2)
    obs = put(
        env,
        [[0.1, 0.2], [0.5, -0.5], [-1.0, 1.0]],
        [[0.0, 0.0], [1.0, 1.0]],
        vel=[[0.01, 0.02], [0.0, 0.0], [0.0, 0.0]],
    )
    assert obs.shape == (1, 3, env.obs_dim) and env.obs_dim == 4 + 4 + 4 + 4
    assert obs[0, 0].tolist() == pytest.approx(
        [0.01, 0.02, 0.1, 0.2, -0.1, -0.2, 0.9, 0.8, 0.4, -0.7, -1.1, 0.8, 0, 0, 0, 0]
    )
    # Agent 1 sees agents 0 and 2, in index order.
    assert obs[0, 1, 8:12].tolist() == pytest.approx([-0.4, 0.7, -1.5, 1.5])
    torch.testing.assert_close(env.global_state(), obs.reshape(1, -1))


# ----------------------------------------------------------------------------- episodes


def test_auto_reset_returns_the_next_episode_and_keeps_the_last_in_info():
    env = SpreadEnv(SpreadConfig(n_agents=3, max_cycles=4), num_envs=5, seed=1)
    actions = torch.ones((5, 3), dtype=torch.int64)
    total = torch.zeros(5, 3)
    for t in range(4):
        obs, reward, terminated, truncated, info = env.step(actions)
        total += reward
        assert not terminated.any()
        assert truncated.all() == (t == 3) and truncated.any() == (t == 3)
    final = info["final_obs"]
    assert not torch.equal(obs, final)
    assert (obs[:, :, :2] == 0).all(), "a new episode starts at rest"
    assert (final[:, :, :2] != 0).any()
    torch.testing.assert_close(info["episode_return"], total)
    assert info["episode_length"].tolist() == [4] * 5
    torch.testing.assert_close(final[:, :, 2:4], info["final_agent_pos"])
    assert env.steps.tolist() == [0] * 5
    torch.testing.assert_close(env.global_state(), obs.reshape(5, -1))


def test_only_finished_envs_reset():
    env = SpreadEnv(SpreadConfig(n_agents=2, max_cycles=3), num_envs=3, seed=0)
    s = env.state
    env.set_state(
        s.agent_pos.clone(),
        s.agent_vel.clone(),
        s.landmark_pos.clone(),
        steps=torch.tensor([0, 1, 0]),
    )
    env.step(torch.full((3, 2), 2))  # everyone moves: velocities become non-zero
    before = SpreadState(*(None if t is None else t.clone() for t in env.state))
    obs, _, _, truncated, info = env.step(torch.full((3, 2), 4))
    assert truncated.tolist() == [False, True, False]
    assert env.steps.tolist() == [2, 0, 2]
    after = env.state
    # Env 1 started over: new landmarks, agents at rest, its first observation returned.
    assert not torch.equal(after.landmark_pos[1], before.landmark_pos[1])
    assert (after.agent_vel[1] == 0).all() and (obs[1, :, :2] == 0).all()
    # Envs 0 and 2 carry on: the state and the returned observation are the stepped ones.
    for e in (0, 2):
        torch.testing.assert_close(after.landmark_pos[e], before.landmark_pos[e], rtol=0, atol=0)
        torch.testing.assert_close(obs[e], info["final_obs"][e], rtol=0, atol=0)
        torch.testing.assert_close(after.agent_pos[e], info["final_agent_pos"][e], rtol=0, atol=0)
        assert (after.agent_vel[e] != 0).any()
    # The finished return is handed over, then only env 1's running return restarts.
    _, reward2, *_, info2 = env.step(torch.zeros((3, 2), dtype=torch.int64))
    torch.testing.assert_close(info2["episode_return"][1], reward2[1])
    assert info2["episode_length"].tolist() == [3, 1, 3]


def test_same_seed_same_episodes_and_reset_seed_restarts():
    def rollout(env: SpreadEnv) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(7)
        out = [env.observations().clone()]
        for _ in range(30):  # crosses an auto-reset
            out.append(env.step(torch.randint(0, 5, (4, 3), generator=g))[0].clone())
        return out

    a = rollout(SpreadEnv(SpreadConfig(), num_envs=4, seed=11))
    b = rollout(SpreadEnv(SpreadConfig(), num_envs=4, seed=11))
    c = rollout(SpreadEnv(SpreadConfig(), num_envs=4, seed=12))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not torch.equal(a[0], c[0])
    env = SpreadEnv(SpreadConfig(), num_envs=4, seed=99)
    env.reset(seed=11)
    assert all(torch.equal(x, y) for x, y in zip(rollout(env), a, strict=True))


def test_reset_positions_are_uniform_in_the_square():
    env = SpreadEnv(SpreadConfig(n_agents=4), num_envs=4096, seed=3)
    s = env.state
    for pos in (s.agent_pos, s.landmark_pos):
        assert pos.min() >= -1 and pos.max() <= 1
        assert pos.mean().abs() < 0.02 and (pos.var() - 1 / 3).abs() < 0.01
    assert (s.agent_vel == 0).all()


@pytest.mark.parametrize(
    ("world", "n_agents", "half_width"),
    [({"world_size": 2.5}, 4, 2.5), ({"scale_world": True}, 12, 2.0),
     ({"scale_world": True, "world_size": 0.5}, 27, 1.5)],
)  # fmt: skip
def test_a_grown_world_spawns_in_its_own_square(world, n_agents, half_width):
    cfg = SpreadConfig(n_agents=n_agents, **world)
    assert cfg.arena == pytest.approx(half_width)  # world_size x sqrt(N / 3) with scale_world
    env = SpreadEnv(cfg, num_envs=2048, seed=3, dtype="float64")
    plain = SpreadEnv(SpreadConfig(n_agents=n_agents), num_envs=2048, seed=3, dtype="float64")
    for pos, base in zip(env.state[::2], plain.state[::2], strict=True):
        assert pos.abs().max() <= half_width and pos.abs().max() > 0.95 * half_width
        # The same draws as the mpe2 world, scaled: the generator's stream does not change.
        torch.testing.assert_close(pos, base * half_width)


def test_the_default_world_is_mpe2s_whatever_n():
    for n in (1, 3, 12):
        assert SpreadConfig(n_agents=n).arena == 1.0
    assert SpreadConfig(n_agents=3, scale_world=True).arena == 1.0


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_batched_envs_equal_single_envs(dtype):
    cfg = SpreadConfig(n_agents=4, local_ratio=0.3, max_cycles=25)
    num_envs = 6
    batch = SpreadEnv(cfg, num_envs=num_envs, seed=5, dtype=dtype)
    start = batch.state
    singles = []
    for e in range(num_envs):
        env = SpreadEnv(cfg, num_envs=1, dtype=dtype)
        env.set_state(
            start.agent_pos[e : e + 1], start.agent_vel[e : e + 1], start.landmark_pos[e : e + 1]
        )
        singles.append(env)
    g = torch.Generator().manual_seed(0)
    tol = {"rtol": 1e-6, "atol": 1e-6} if dtype == "float32" else {"rtol": 1e-12, "atol": 1e-12}
    for _ in range(cfg.max_cycles):
        actions = torch.randint(0, 5, (num_envs, 4), generator=g)
        _, reward, _, truncated, info = batch.step(actions)
        for e, env in enumerate(singles):
            _, r1, _, tr1, info1 = env.step(actions[e : e + 1])
            torch.testing.assert_close(reward[e : e + 1], r1, **tol)
            torch.testing.assert_close(info["final_obs"][e : e + 1], info1["final_obs"], **tol)
            assert truncated[e] == tr1[0]


def test_more_landmarks_than_agents():
    env = SpreadEnv(SpreadConfig(n_agents=2, n_landmarks=5), num_envs=3)
    obs, reward, *_ = env.step(torch.zeros((3, 2), dtype=torch.int64))
    assert obs.shape == (3, 2, 4 + 10 + 4) and reward.shape == (3, 2)
    assert env.global_state().shape == (3, 2 * 18)


# ----------------------------------------------------------------------------- compile


def test_compile_failure_falls_back_to_eager(monkeypatch, caplog):
    def broken(fn, **_):
        def run(*args):
            raise RuntimeError("no C++ compiler found")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    env = SpreadEnv(SpreadConfig(), num_envs=2, compile=True, seed=0)
    reference = SpreadEnv(SpreadConfig(), num_envs=2, seed=0)
    assert env.compiled
    actions = torch.zeros((2, 3), dtype=torch.int64)
    with caplog.at_level(logging.WARNING, logger=spread.__name__):
        obs, *_ = env.step(actions)
    assert not env.compiled and "no C++ compiler found" in caplog.text
    torch.testing.assert_close(obs, reference.step(actions)[0])


def test_compile_unavailable_runs_eagerly(monkeypatch):
    def missing(fn, **_):
        raise RuntimeError("torch.compile is not supported on this platform")

    monkeypatch.setattr(torch, "compile", missing)
    env = SpreadEnv(SpreadConfig(), num_envs=2, compile=True, seed=4)
    assert not env.compiled
    reference = SpreadEnv(SpreadConfig(), num_envs=2, seed=4)
    actions = torch.tensor([[1, 2, 3], [4, 0, 1]])
    torch.testing.assert_close(env.step(actions)[0], reference.step(actions)[0], rtol=0, atol=0)


def test_out_of_memory_is_not_mistaken_for_a_compiler_failure(monkeypatch):
    def compiled(fn, **_):
        def run(*args):
            raise torch.OutOfMemoryError("CUDA out of memory")

        return run

    monkeypatch.setattr(torch, "compile", compiled)
    env = SpreadEnv(SpreadConfig(), num_envs=2, compile=True)
    with pytest.raises(torch.OutOfMemoryError):
        env.step(torch.zeros((2, 3), dtype=torch.int64))
    assert env.compiled


# ----------------------------------------------------------------------------- ownership


def test_env_shares_no_storage_with_its_caller():
    env = SpreadEnv(SpreadConfig(n_agents=2), num_envs=1, dtype="float64")
    pos = torch.tensor([[[0.1, 0.2], [0.5, 0.5]]], dtype=torch.float64)
    vel = torch.zeros(1, 2, 2, dtype=torch.float64)
    landmarks = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]], dtype=torch.float64)
    obs = env.set_state(pos, vel, landmarks).clone()
    pos += 10.0  # the caller reuses its buffer
    torch.testing.assert_close(env.state.agent_pos, pos - 10.0)
    torch.testing.assert_close(env.observations(), obs)
    steps = env.steps
    env.step(torch.zeros((1, 2), dtype=torch.int64))
    assert steps.tolist() == [0], "env.steps must be a snapshot, not the live counter"


def test_actions_that_carry_gradients_are_taken_as_data():
    logits = torch.zeros((2, 3, 5), requires_grad=True)
    env = SpreadEnv(SpreadConfig(continuous_actions=True), num_envs=2)
    obs, reward, *_ = env.step(torch.sigmoid(logits))
    assert not obs.requires_grad and not reward.requires_grad


def test_numpy_integers_are_integers():
    cfg = SpreadConfig(n_agents=np.int64(2), max_cycles=np.int32(5))
    env = SpreadEnv(cfg, num_envs=np.int64(3), seed=np.uint32(7))
    assert env.num_envs == 3 and env.seed == 7 and env.obs_dim == 12
    env.step(np.zeros((3, 2), dtype=np.int64))


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_agents": 0}, "n_agents must be >= 1"),
        ({"n_agents": 2.5}, "n_agents must be an integer"),
        ({"n_landmarks": 0}, "n_landmarks must be >= 1"),
        ({"local_ratio": -0.1}, r"local_ratio must be in \[0, 1\]"),
        ({"local_ratio": 1.5}, r"local_ratio must be in \[0, 1\]"),
        ({"local_ratio": "half"}, "local_ratio must be a number"),
        ({"max_cycles": 0}, "max_cycles must be >= 1"),
        ({"continuous_actions": "yes"}, "continuous_actions must be true or false"),
        ({"world_size": 0}, "world_size must be > 0"),
        ({"world_size": -1.0}, "world_size must be > 0"),
        ({"world_size": math.inf}, "world_size must be a finite number"),
        ({"scale_world": "yes"}, "scale_world must be true or false"),
    ],
)
def test_bad_config_names_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SpreadConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, "num_envs must be >= 1"),
        ({"device": "tpu"}, "device must be one of cpu, cuda, mps"),
        ({"device": "banana:7"}, "device must be one of"),
        ({"dtype": "float16"}, "dtype must be float32 or float64"),
        ({"dtype": torch.int32}, "dtype must be float32 or float64"),
        ({"seed": -1}, "seed must be >= 0"),
        ({"seed": 2**64}, "seed must be <= 9223372036854775807"),
        ({"seed": 1.0}, "seed must be an integer"),
    ],
)
def test_bad_env_arguments_name_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SpreadEnv(SpreadConfig(), **kwargs)


def test_a_world_too_big_for_any_machine_is_refused_before_anything_is_allocated():
    # Observations [E, N, D] with D = 4 + 2L + 4(N - 1) = 6e6: 1024 * 1e6 * 6e6 float32s.
    with pytest.raises(ValueError, match=r"^n_agents=1000000 with num_envs=1024 needs about "
                       r"24,576,000 GB per step for its observations alone \(this machine has "
                       r"[\d,]+ GB\); use fewer agents or envs$"):  # fmt: skip
        SpreadEnv(SpreadConfig(n_agents=10**6), num_envs=1024)
    # Partial views keep observations small; the pairwise offsets [N, N, 2, E] are not.
    small_view = SpreadConfig(n_agents=10**6, num_agent_neighbors=2, num_landmark_neighbors=2)
    with pytest.raises(ValueError, match="8,192,000 GB per step for its pairwise distances"):
        SpreadEnv(small_view, num_envs=1024)


def test_the_memory_bound_on_cuda_is_the_gpus_own(monkeypatch):
    gpu = types.SimpleNamespace(total_memory=80 * 10**9)
    monkeypatch.setattr(torch.cuda, "get_device_properties", lambda device: gpu)
    cfg, cuda = SpreadConfig(n_agents=1000), torch.device("cuda")
    # 4096 * 1000 * 6000 float64s: 196.6 GB of observations.
    with pytest.raises(ValueError, match=r"needs about 197 GB .* \(this GPU has 80 GB\)"):
        spread.check_memory(cfg, 4096, cuda, torch.float64)
    spread.check_memory(cfg, 1024, cuda, torch.float64)  # 49 GB: left to torch


def test_settings_and_metrics_import_without_torch():
    code = "import sys, spreadlab.envs.config, spreadlab.eval.metrics, spreadlab.envs\n"
    code += "assert 'torch' not in sys.modules, 'torch was imported'"
    here = str(Path(spreadlab.__file__).parents[1])  # this checkout's package, not an installed one
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "PYTHONPATH": here})


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA message")
def test_cuda_without_cuda_is_a_clear_error():
    with pytest.raises(ValueError, match="CUDA is not available"):
        SpreadEnv(SpreadConfig(), device="cuda")


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        (torch.zeros((2, 2), dtype=torch.int64), r"shape \[2, 3\]"),
        (torch.zeros((2, 3, 1), dtype=torch.int64), r"shape \[2, 3\]"),
        (torch.zeros((2, 3)), "integer tensor"),
        (torch.full((2, 3), 5), r"in 0\.\.4, got values in 5\.\.5"),
        (torch.full((2, 3), -1), r"in 0\.\.4"),
        (torch.zeros((2, 3), dtype=torch.bool), "integer tensor"),
    ],
)
def test_bad_discrete_actions(actions, message):
    env = SpreadEnv(SpreadConfig(), num_envs=2)
    before = env.observations().clone()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    torch.testing.assert_close(env.observations(), before)
    assert env.steps.tolist() == [0, 0], "a rejected step must not advance the env"


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        (torch.zeros((2, 3)), r"shape \[2, 3, 5\] \(continuous\)"),
        (torch.zeros((2, 3, 5), dtype=torch.int64), "floating-point"),
        (torch.full((2, 3, 5), float("nan")), "NaN"),
        (torch.full((2, 3, 5), float("inf")), "must be finite, got an infinite value"),
        (torch.full((2, 3, 5), -float("inf")), "must be finite, got an infinite value"),
    ],
)
def test_bad_continuous_actions(actions, message):
    env = SpreadEnv(SpreadConfig(continuous_actions=True), num_envs=2)
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    assert env.steps.tolist() == [0, 0], "a rejected step must not advance the env"


def test_finite_continuous_actions_out_of_range_are_clipped_as_mpe2_clips():
    """1e30 is finite: clipped to 1 (mpe2's ClipOutOfBoundsWrapper), the same step as 1."""
    big, one = (SpreadEnv(SpreadConfig(continuous_actions=True), num_envs=2, seed=0)
                for _ in range(2))  # fmt: skip
    huge = torch.full((2, 3, 5), 1e30)
    huge[..., 1] = -1e30
    clipped = torch.ones((2, 3, 5))
    clipped[..., 1] = 0.0
    torch.testing.assert_close(big.step(huge)[0], one.step(clipped)[0])


@pytest.mark.parametrize(
    ("field", "message"),
    [
        ("agent_pos", r"agent_pos must have shape \[1, 3, 2\]"),
        ("nan", "agent_vel must be finite in float32"),
        ("overflow", "landmark_pos must be finite in float32"),
        ("ints", "landmark_pos must be a floating-point tensor"),
        ("steps", "steps must be in 0..24"),
        ("steps_shape", r"steps must be an integer or an integer tensor of shape \[1\]"),
        ("steps_float", "steps must be an integer"),
    ],
)
def test_bad_set_state(field, message):
    env = SpreadEnv(SpreadConfig(), num_envs=1)
    before = env.observations().clone()
    pos, vel, landmarks = torch.zeros(1, 3, 2), torch.zeros(1, 3, 2), torch.zeros(1, 3, 2)
    steps: object = 0
    if field == "agent_pos":
        pos = torch.zeros(1, 2, 2)
    elif field == "nan":
        vel = torch.full((1, 3, 2), float("nan"))
    elif field == "overflow":  # finite in float64, inf once the float32 env stores it
        landmarks = torch.full((1, 3, 2), 1e300, dtype=torch.float64)
    elif field == "ints":
        landmarks = torch.zeros(1, 3, 2, dtype=torch.int64)
    elif field == "steps":
        steps = 25
    elif field == "steps_shape":
        steps = torch.tensor([1, 2])
    else:
        steps = 1.5
    with pytest.raises(ValueError, match=message):
        env.set_state(pos, vel, landmarks, steps=steps)
    torch.testing.assert_close(env.observations(), before)


def test_state_dict_resumes_exactly_across_auto_resets():
    cfg = SpreadConfig(n_agents=3, max_cycles=6)
    g = torch.Generator().manual_seed(1)
    actions = [torch.randint(0, 5, (4, 3), generator=g) for _ in range(20)]
    env = SpreadEnv(cfg, num_envs=4, seed=2)
    for a in actions[:8]:
        env.step(a)
    saved = env.state_dict()
    expected = [env.step(a)[0] for a in actions[8:]]
    restored = SpreadEnv(cfg, num_envs=4, seed=99)
    restored.load_state_dict(saved)
    for a, want in zip(actions[8:], expected, strict=True):
        torch.testing.assert_close(restored.step(a)[0], want, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"env state agent_pos: expected shape \[3, 2, 5\]"):
        SpreadEnv(cfg, num_envs=5).load_state_dict(saved)


def test_off_diagonal_keeps_each_row_in_order_without_its_diagonal():
    for n in (1, 2, 3, 5):
        pairs = torch.arange(n * n * 2).reshape(n, n, 2)
        mask = ~torch.eye(n, dtype=torch.bool)
        torch.testing.assert_close(spread.off_diagonal(pairs), pairs[mask].reshape(n, n - 1, 2))


def test_nearest_keeps_the_k_closest_in_order_and_pads_with_zeros():
    from spreadlab.envs.spread import nearest

    # One agent, three entities at distances 3, 1, 2 (envs-last: [N, M, 2, E] with E = 1).
    rel = torch.tensor([[[3.0, 0.0], [0.0, -1.0], [2.0, 0.0]]]).unsqueeze(-1)
    assert nearest(rel, 2)[0, :, :, 0].tolist() == [[0.0, -1.0], [2.0, 0.0]]
    padded = nearest(rel, 5)[0, :, :, 0].tolist()
    assert padded == [[0.0, -1.0], [2.0, 0.0], [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    assert nearest(rel[:, :0], 2).shape == (1, 2, 2, 1)  # nobody to see: all padding


def test_partial_observation_size_does_not_depend_on_n():
    sizes = set()
    for n in (3, 10, 40):
        cfg = SpreadConfig(n_agents=n, num_landmark_neighbors=3, num_agent_neighbors=2)
        env = SpreadEnv(cfg, num_envs=2, seed=0)
        obs, *_ = env.step(torch.zeros(2, n, dtype=torch.int64))
        assert obs.shape == (2, n, cfg.obs_dim)
        sizes.add(cfg.obs_dim)
    assert sizes == {4 + 2 * 3 + 4 * 2}
    with pytest.raises(ValueError, match="num_agent_neighbors must be >= 1"):
        SpreadConfig(num_agent_neighbors=0)


def test_reset_envs_starts_over_only_where_asked():
    env = SpreadEnv(SpreadConfig(n_agents=2), num_envs=3, seed=0)
    env.step(torch.full((3, 2), 2))
    before = SpreadState(*(None if t is None else t.clone() for t in env.state))
    obs = env.reset_envs(torch.tensor([False, True, False]))
    assert env.steps.tolist() == [1, 0, 1]
    after = env.state
    assert not torch.equal(after.landmark_pos[1], before.landmark_pos[1])
    assert (after.agent_vel[1] == 0).all() and (obs[1, :, :2] == 0).all()
    for e in (0, 2):
        assert torch.equal(after.agent_pos[e], before.agent_pos[e])
        assert torch.equal(after.landmark_pos[e], before.landmark_pos[e])
    # Envs at different steps end at different steps: env 1 one step later than the others.
    for _ in range(23):
        env.step(torch.zeros((3, 2), dtype=torch.int64))
    truncated = env.step(torch.zeros((3, 2), dtype=torch.int64))[3]
    assert truncated.tolist() == [True, False, True]
    assert env.steps.tolist() == [0, 25 - 1, 0]


def test_reset_envs_refuses_a_mask_of_the_wrong_shape_or_type():
    env = SpreadEnv(num_envs=3)
    with pytest.raises(ValueError, match=r"mask must be a bool tensor of shape \[3\]"):
        env.reset_envs(torch.tensor([True, False]))
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        env.reset_envs(torch.tensor([1, 0, 1]))
