"""PettingZoo both ways: the reference backend behind our API, and our env as a ParallelEnv."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
import torch
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)

from spreadlab.envs import make_env
from spreadlab.envs import pettingzoo as spread_pettingzoo
from spreadlab.envs.config import LANDMARK_SIZE
from spreadlab.envs.pettingzoo import (
    AGENT_RGB,
    FRAME_SIZE,
    LANDMARK_RGB,
    PettingZooSpreadEnv,
    SpreadParallelEnv,
    draw_frame,
)
from spreadlab.envs.spread import SpreadConfig, SpreadEnv
from spreadlab.eval.rollout import rollout_episodes


@pytest.mark.parametrize("continuous", [False, True])
def test_reference_backend_and_torch_env_agree_across_auto_resets(continuous):
    cfg = SpreadConfig(n_agents=3, max_cycles=10, continuous_actions=continuous)
    ref = PettingZooSpreadEnv(cfg, num_envs=3, seed=4, dtype="float64")
    ours = SpreadEnv(cfg, num_envs=3, dtype="float64")
    torch.testing.assert_close(ours.set_state(*ref.state), ref.observations(), atol=1e-6, rtol=0)
    g = torch.Generator().manual_seed(0)
    for t in range(30):  # three episodes
        if continuous:
            actions = torch.rand((3, 3, 5), generator=g)
        else:
            actions = torch.randint(0, 5, (3, 3), generator=g)
        ref_out, our_out = ref.step(actions), ours.step(actions)
        for key in ref_out[4]:
            torch.testing.assert_close(
                ref_out[4][key].double(), our_out[4][key].double(), atol=1e-6, rtol=0, msg=key
            )
        torch.testing.assert_close(ref_out[1], our_out[1], atol=1e-6, rtol=0)
        assert torch.equal(ref_out[3], our_out[3])
        end = t % 10 == 9
        assert bool(ref_out[3].all()) == end and bool(ref_out[3].any()) == end
        if end:
            # Each side drew its own next episode; continue from the reference's.
            assert (ref_out[0][:, :, :2] == 0).all()
            ours.set_state(*ref.state)


def test_reference_global_state_is_mpe2_state():
    ref = PettingZooSpreadEnv(SpreadConfig(n_agents=4), num_envs=2, seed=0)
    ref.step(torch.randint(0, 5, (2, 4)))
    mpe2_states = np.stack([env.unwrapped.state() for env in ref.envs])
    np.testing.assert_array_equal(ref.global_state().numpy(), mpe2_states)


def test_reference_backend_grows_its_world_like_the_batched_env():
    """mpe2 has no world size: the backend scales mpe2's own spawn draws, so the worlds differ
    from the default ones by exactly that factor and everything mpe2 then computes follows."""
    grown = PettingZooSpreadEnv(SpreadConfig(n_agents=12, scale_world=True), num_envs=2, seed=4)
    plain = PettingZooSpreadEnv(SpreadConfig(n_agents=12), num_envs=2, seed=4)
    for pos, base in zip(grown.state[::2], plain.state[::2], strict=True):
        torch.testing.assert_close(pos, base * 2.0)
    # The observation holds the agent's own position at slots 2:4, now in the grown world.
    torch.testing.assert_close(grown.observations()[..., 2:4], grown.state.agent_pos)
    for _ in range(3):
        grown.step(torch.randint(0, 5, (2, 12)))
    mpe2_states = np.stack([env.unwrapped.state() for env in grown.envs])
    np.testing.assert_array_equal(grown.global_state().numpy(), mpe2_states)


def test_reference_backend_is_seeded_per_env():
    a = PettingZooSpreadEnv(SpreadConfig(), num_envs=2, seed=8)
    b = PettingZooSpreadEnv(SpreadConfig(), num_envs=2, seed=8)
    torch.testing.assert_close(a.observations(), b.observations(), rtol=0, atol=0)
    assert not torch.equal(a.observations()[0], a.observations()[1])


def test_reference_backend_rejects_what_mpe2_cannot_do():
    with pytest.raises(ValueError, match="n_landmarks must equal n_agents"):
        PettingZooSpreadEnv(SpreadConfig(n_agents=2, n_landmarks=3))
    ref = PettingZooSpreadEnv(SpreadConfig(), num_envs=1)
    with pytest.raises(ValueError, match=r"in 0\.\.4"):
        ref.step(torch.full((1, 3), 7))


def test_make_env_switches_backends():
    cfg = SpreadConfig(n_agents=2)
    assert isinstance(make_env(cfg, backend="torch", num_envs=2), SpreadEnv)
    assert isinstance(make_env(cfg, backend="pettingzoo", num_envs=2), PettingZooSpreadEnv)
    with pytest.raises(ValueError, match="backend must be one of torch, pettingzoo"):
        make_env(cfg, backend="jax")


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("n_agents", [1, 3, 7])
def test_parallel_env_passes_pettingzoo_api_test(n_agents, continuous):
    cfg = SpreadConfig(n_agents=n_agents, continuous_actions=continuous)
    parallel_api_test(SpreadParallelEnv(cfg), num_cycles=1000)


def test_a_partially_observing_env_passes_the_api_test_and_its_aec_form_too():
    cfg = {"n_agents": 7, "num_landmark_neighbors": 3, "num_agent_neighbors": 2}
    parallel_api_test(spread_pettingzoo.parallel_env(**cfg), num_cycles=200)
    api_test(spread_pettingzoo.env(**cfg), num_cycles=200)  # through parallel_to_aec
    max_cycles_test(spread_pettingzoo)  # parallel_env(max_cycles=4) and env(max_cycles=4)
    with pytest.raises(ValueError, match=r"parallel_env: .*'N'"):
        spread_pettingzoo.parallel_env(N=3)  # mpe2's name for it is not ours


def test_rgb_array_frames_show_the_agents_and_landmarks_where_they_are():
    env = spread_pettingzoo.parallel_env(render_mode="rgb_array", max_cycles=3)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (FRAME_SIZE, FRAME_SIZE, 3) and frame.dtype == np.uint8
    agents = env._env.state.agent_pos[0].double().numpy()
    landmarks = env._env.state.landmark_pos[0].double().numpy()
    reach = np.abs(np.concatenate([agents, landmarks])).max()
    scale = 0.9 * (FRAME_SIZE / 2) / reach  # the farthest entity at 90% of the half-width

    def pixel(pos):  # row = y down from the top, column = x
        return frame[int(FRAME_SIZE / 2 - pos[1] * scale), int(FRAME_SIZE / 2 + pos[0] * scale)]

    for pos in landmarks:  # drawn last (mpe2's order): their centres are landmark grey
        assert tuple(pixel(pos)) == LANDMARK_RGB
    clear = [p for p in agents if np.linalg.norm(landmarks - p, axis=1).min() > LANDMARK_SIZE]
    assert clear  # seed 0 starts no agent on a landmark
    for pos in clear:
        assert tuple(pixel(pos)) == AGENT_RGB
    assert tuple(frame[0, 0]) == (255, 255, 255)
    # After the episode's last step (the env auto-resets inside) the frame shows where that
    # episode ended, not the next one's start.
    for _ in range(3):
        *_, truncated, _ = env.step({a: 2 for a in env.agents})
    assert all(truncated.values())
    batched = SpreadEnv(SpreadConfig(max_cycles=3), num_envs=1, seed=0)  # the same episode
    batched.reset(seed=0)
    for _ in range(3):
        *_, info = batched.step(torch.full((1, 3), 2))
    final = (info["final_agent_pos"][0].double().numpy(),
             info["final_landmark_pos"][0].double().numpy())  # fmt: skip
    ended = env.render()
    assert np.array_equal(ended, draw_frame(*final)) and not np.array_equal(ended, frame)


def test_pettingzoo_render_test_in_both_modes(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # a window without a display
    render_test(lambda render_mode=None: spread_pettingzoo.env(render_mode=render_mode))
    with pytest.raises(ValueError, match="render_mode must be None, human, rgb_array"):
        SpreadParallelEnv(render_mode="ansi")


@pytest.mark.parametrize("continuous", [False, True])
def test_parallel_env_passes_pettingzoo_seed_test(continuous):
    cfg = SpreadConfig(continuous_actions=continuous)
    parallel_seed_test(lambda: SpreadParallelEnv(cfg))


def test_parallel_env_episode_matches_the_batched_env():
    cfg = SpreadConfig(n_agents=3, max_cycles=5)
    par = SpreadParallelEnv(cfg)
    obs, infos = par.reset(seed=3)
    batched = SpreadEnv(cfg, num_envs=1, seed=3)
    np.testing.assert_array_equal(
        np.stack([obs[a] for a in par.possible_agents]), batched.observations()[0].numpy()
    )
    assert set(infos) == set(par.possible_agents)
    for t in range(5):
        actions = {a: (i + t) % 5 for i, a in enumerate(par.agents)}
        obs, rewards, terms, truncs, _ = par.step(actions)
        _, reward, _, _, info = batched.step(torch.tensor([[actions[a] for a in obs]]))
        np.testing.assert_array_equal(
            np.stack([obs[a] for a in par.possible_agents]), info["final_obs"][0].numpy()
        )
        assert [rewards[a] for a in par.possible_agents] == pytest.approx(reward[0].tolist())
        assert all(truncs.values()) == (t == 4) and not any(terms.values())
        np.testing.assert_array_equal(par.state(), info["final_obs"][0].reshape(-1).numpy())
    assert par.agents == []
    with pytest.raises(ValueError, match="call reset"):
        par.step({})


def test_parallel_env_rejects_bad_actions():
    par = SpreadParallelEnv(SpreadConfig())
    par.reset(seed=0)
    with pytest.raises(ValueError, match="missing for agent_2"):
        par.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(ValueError, match="integer tensor"):
        par.step({a: 1.5 for a in par.agents})
    with pytest.raises(ValueError, match=r"in 0\.\.4"):
        par.step({a: 9 for a in par.agents})


def test_reference_runs_with_neighbouring_seeds_share_no_env():
    a = PettingZooSpreadEnv(SpreadConfig(), num_envs=4, seed=0).observations()
    b = PettingZooSpreadEnv(SpreadConfig(), num_envs=4, seed=1).observations()
    for i in range(4):
        for j in range(4):
            assert not torch.equal(a[i], b[j]), (i, j)


def test_reference_backend_takes_actions_with_gradients():
    ref = PettingZooSpreadEnv(SpreadConfig(continuous_actions=True), num_envs=2)
    ref.step(torch.sigmoid(torch.zeros((2, 3, 5), requires_grad=True)))


def test_reference_state_dict_resumes_exactly_through_a_weights_only_load():
    import io

    cfg = SpreadConfig(max_cycles=5)
    env = PettingZooSpreadEnv(cfg, num_envs=2, seed=1)
    g = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, 5, (2, 3), generator=g) for _ in range(20)]
    for a in actions[:7]:
        env.step(a)
    buffer = io.BytesIO()
    torch.save(env.state_dict(), buffer)
    saved = torch.load(io.BytesIO(buffer.getvalue()), weights_only=True)
    expected = [env.step(a)[0] for a in actions[7:]]  # crosses two auto-resets
    restored = PettingZooSpreadEnv(cfg, num_envs=2, seed=5)
    restored.load_state_dict(saved)
    for a, want in zip(actions[7:], expected, strict=True):
        torch.testing.assert_close(restored.step(a)[0], want, rtol=0, atol=0)


def test_an_evaluation_on_mpe2_lets_its_envs_go(monkeypatch):
    # SuperSuit's unbounded per-wrapper space caches kept every mpe2 env alive: a process
    # scoring run after run on mpe2 grew until the kernel killed it.
    made: list[weakref.ref] = []
    make = spread_pettingzoo.make_reference_env

    def recorded(config):
        env = make(config)
        made.append(weakref.ref(env.unwrapped))
        return env

    monkeypatch.setattr(spread_pettingzoo, "make_reference_env", recorded)

    def stay(obs):
        return torch.zeros(obs.shape[:2], dtype=torch.int64), None

    episodes = rollout_episodes(stay, SpreadConfig(max_cycles=3), 4, backend="pettingzoo")
    assert episodes.rewards.shape == (4, 3, 3)
    gc.collect()
    assert len(made) == 4 and all(ref() is None for ref in made)
    # The surface mpe2 draws on is dropped: the env never renders through it.
    plain = make(SpreadConfig())
    assert plain.unwrapped.screen is None
    spread_pettingzoo.release_reference_envs([plain])
