"""The env's state as one value (``EnvState``): its generic operations by hand, checkpoints that
round-trip with every scenario on, and a staggered auto-reset that touches only the done envs."""

from __future__ import annotations

import io

import pytest
import torch

from spreadlab.envs import spread
from spreadlab.envs.spread import ENV_AXIS, EnvState, SpreadConfig, SpreadEnv

EVERY_SCENARIO = {"landmark_speed": 0.8, "delivery_hold": 2, "obs_noise": 0.05,
                  "action_delay": 2, "accel_spread": 0.3, "max_speed": 1.5}  # fmt: skip
# The keys state_dict wrote before the state was one value: old checkpoints carry exactly these.
CHECKPOINT_KEYS = {"agent_pos", "agent_vel", "landmark_pos", "steps", "episode_return", "obs",
                   "lockstep", "generator", "seed"}  # fmt: skip
SCENARIO_KEYS = {"landmark_vel", "hold", "age", "deliveries", "delivery_steps", "action_queue"}


def filled(value: float, e: int = 4, n: int = 3, num_l: int = 2, d: int = 5) -> EnvState:
    """A state of every field (2 steps of delay, continuous actions) holding ``value``."""

    def full(*shape: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        return torch.full(shape, value, dtype=dtype)

    long = torch.int64
    return EnvState(full(n, 2, e), full(n, 2, e), full(num_l, 2, e), full(e, dtype=long),
                    full(e, n), full(e, n, d), full(num_l, 2, e), full(num_l, e, dtype=long),
                    full(num_l, e, dtype=long), full(e, dtype=long), full(e, dtype=long),
                    full(2, e, n, 5, dtype=torch.float32))  # fmt: skip


def test_every_field_has_an_env_axis_of_size_e():
    assert set(ENV_AXIS) == set(EnvState._fields)
    for name, value in spread.state_fields(filled(0.0, e=4)).items():
        assert value.shape[ENV_AXIS[name]] == 4, name


def test_where_done_takes_the_new_value_only_in_done_envs_along_each_fields_axis():
    done = torch.tensor([False, True, False, True])
    merged = spread.where_done(done, filled(1.0), filled(0.0))
    for name, value in spread.state_fields(merged).items():
        per_env = value.movedim(ENV_AXIS[name], 0).reshape(4, -1)  # [E, rest]
        assert (per_env[[1, 3]] == 1).all() and (per_env[[0, 2]] == 0).all(), name
        assert value.dtype == getattr(filled(0.0), name).dtype, name
    # A field a scenario does not have stays absent.
    sparse = filled(0.0)._replace(hold=None)
    assert spread.where_done(done, filled(1.0)._replace(hold=None), sparse).hold is None


def test_zero_counters_leaves_the_world_and_keeps_each_dtype():
    zeroed = spread.zero_counters(filled(3.0))
    for name, value in spread.state_fields(zeroed).items():
        assert value.dtype == getattr(filled(3.0), name).dtype
        assert (value == (0 if name in spread.COUNTERS else 3)).all(), name
    assert set(spread.COUNTERS) == {"steps", "episode_return"} | SCENARIO_KEYS - {"landmark_vel"}


def test_restore_names_the_first_field_of_the_wrong_shape_and_changes_nothing():
    like = filled(0.0)
    saved = {k: v + 1 for k, v in spread.state_fields(like).items()}
    saved["hold"] = torch.zeros(2, 5, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"env state hold: expected shape \[2, 4\], got \[2, 5\]"):
        spread.restore_state(saved, like)
    del saved["hold"]
    with pytest.raises(ValueError, match=r"env state hold: expected shape \[2, 4\], got None"):
        spread.restore_state(saved, like)
    assert (like.agent_pos == 0).all()


def test_restore_converts_to_the_envs_dtypes_but_keeps_the_action_queues():
    like = filled(0.0)
    saved = {k: (v + 1).to(torch.float16) for k, v in spread.state_fields(like).items()}
    restored = spread.restore_state(saved, like)
    assert restored.agent_pos.dtype == torch.float64 and restored.steps.dtype == torch.int64
    assert restored.action_queue is not None and restored.action_queue.dtype == torch.float16
    assert all((v == 1).all() for v in spread.state_fields(restored).values())
    saved["agent_pos"] += 1  # the env's copy is its own
    assert (restored.agent_pos == 1).all()


def test_checkpoint_keys_are_the_field_names_as_before():
    plain = SpreadEnv(SpreadConfig(), num_envs=2).state_dict()
    assert set(plain) == CHECKPOINT_KEYS
    every = SpreadEnv(SpreadConfig(**EVERY_SCENARIO), num_envs=2).state_dict()
    assert set(every) == CHECKPOINT_KEYS | SCENARIO_KEYS
    assert every["agent_pos"].shape == (3, 2, 2) and every["action_queue"].shape == (2, 2, 3)
    assert every["episode_return"].shape == (2, 3) and every["hold"].shape == (3, 2)


def test_a_checkpoint_with_every_scenario_round_trips_through_torch_save():
    cfg = SpreadConfig(n_agents=3, max_cycles=5, continuous_actions=True, **EVERY_SCENARIO)
    env = SpreadEnv(cfg, num_envs=6, seed=1, dtype="float64")
    env.set_state(*(t.clone() for t in env.state[:3]), steps=torch.arange(6) % 5)  # staggered ends
    g = torch.Generator().manual_seed(2)
    actions = [torch.rand((6, 3, 5), generator=g) for _ in range(12)]  # float32 in a float64 env
    for a in actions[:4]:
        env.step(a)
    buffer = io.BytesIO()
    torch.save(env.state_dict(), buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    assert saved["action_queue"].dtype == torch.float32  # the chosen actions' precision
    later = [env.step(a) for a in actions[4:]]
    other = SpreadEnv(cfg, num_envs=6, seed=99, dtype="float64")
    other.load_state_dict(saved)
    again = other.state_dict()
    assert set(again) == set(saved)
    for key, value in saved.items():
        assert torch.equal(torch.as_tensor(again[key]), torch.as_tensor(value)), key
    torch.testing.assert_close(other.observations(), saved["obs"], rtol=0, atol=0)
    for a, (obs, reward, _, truncated, info) in zip(actions[4:], later, strict=True):
        obs2, reward2, _, truncated2, info2 = other.step(a)
        assert torch.equal(obs, obs2) and torch.equal(reward, reward2)
        assert torch.equal(truncated, truncated2)
        assert torch.equal(info["episode_return"], info2["episode_return"])
        assert torch.equal(info["delivery_steps"], info2["delivery_steps"])
    assert torch.equal(other.state.agent_pos, env.state.agent_pos)


def test_a_staggered_auto_reset_changes_only_the_done_envs():
    options = {k: v for k, v in EVERY_SCENARIO.items() if k != "obs_noise"}
    cfg = SpreadConfig(n_agents=3, max_cycles=4, **options)
    env = SpreadEnv(cfg, num_envs=5, seed=3, dtype="float64")
    g = torch.Generator().manual_seed(4)
    env.set_state(*(t.clone() for t in env.state[:3]), steps=torch.tensor([0, 0, 1, 0, 0]))
    for _ in range(2):  # velocities, queues, holds and returns away from zero
        env.step(torch.randint(0, 5, (5, 3), generator=g))
    # Delivery counters away from zero too, and in env 2 landmark 0 where agent 0 will be after
    # the step (drifting 0.08, within the 0.1 of a hold): held, but not yet delivered.
    before = {**env.state_dict(), "hold": torch.ones(3, 5, dtype=torch.int64),
              "deliveries": torch.full((5,), 2), "delivery_steps": torch.full((5,), 7)}  # fmt: skip
    before["landmark_pos"][0, :, 2] = (
        before["agent_pos"][0, :, 2] + before["agent_vel"][0, :, 2] * 0.1
    )
    before["hold"][0, 2] = 0
    env.load_state_dict(before)
    for name in set(spread.COUNTERS) - {"steps"}:
        assert (before[name].select(ENV_AXIS[name], 2) != 0).any(), name
    actions = torch.randint(0, 5, (5, 3), generator=g)
    # The same worlds where nobody finishes (env 2 is at step 3 of 4, the others at step 2).
    unfinished = SpreadEnv(cfg, num_envs=5, dtype="float64")
    unfinished.load_state_dict({**before, "steps": torch.tensor([2, 2, 0, 2, 2])})
    _, _, _, truncated, _ = env.step(actions)
    unfinished.step(actions)
    assert truncated.tolist() == [False, False, True, False, False]
    after, stepped = env.state_dict(), unfinished.state_dict()
    assert stepped["hold"][0, 2] == 1
    for name in (set(EnvState._fields) & set(after)) - {"steps"}:
        axis = ENV_AXIS[name]
        for e in (0, 1, 3, 4):  # carried on: the step, and nothing else
            assert torch.equal(after[name].select(axis, e), stepped[name].select(axis, e)), name
        fresh = after[name].select(axis, 2)
        if name in spread.COUNTERS or name == "agent_vel":
            assert (fresh == 0).all(), name
        else:
            assert not torch.equal(fresh, stepped[name].select(axis, 2)), name
    assert after["steps"].tolist() == [3, 3, 0, 3, 3]
    obs = after["obs"][2]  # env 2's first observation: at rest, where its agents now are
    assert (obs[:, :2] == 0).all()
    torch.testing.assert_close(obs[:, 2:4], after["agent_pos"][:, :, 2], rtol=0, atol=0)
    speed = after["landmark_vel"][:, :, 2].norm(dim=1)
    torch.testing.assert_close(speed, torch.full_like(speed, 0.8))
