"""The trainer contract (``spreadlab.algos.base.Trainer``) on every registered algorithm: what the
training driver relies on to run, checkpoint, resume and evaluate any of them. Parametrized over
``ALGOS`` itself, so an algorithm is held to it from the moment it is registered."""

from __future__ import annotations

import copy
import dataclasses
import io
from typing import Any

import pytest
import torch
import yaml

from spreadlab.algos import ALGOS, VARIANTS, Trainer
from spreadlab.common.checkpoint import rng_states, set_rng_states
from spreadlab.config import resolve
from spreadlab.envs.spread import N_ACTIONS, SpreadConfig, SpreadEnv
from spreadlab.eval.rollout import rollout_episodes

ENV = SpreadConfig(n_agents=2, max_cycles=10)
BUDGET = 120
"""Env steps: 3 iterations of 4 envs x 10-step episodes (replay learners), 6 of 4 x 5 (PPO)."""
TINY = {
    "num_envs": 4,
    "rollout_steps": 5,
    "hidden": 8,
    "layers": 1,
    "epochs": 2,
    "minibatches": 2,
    "buffer_episodes": 8,
    "learning_starts": 4,
    "batch_size": 16,
    "updates_per_iteration": 2,
    "mixing_embed": 4,
    "hypernet_hidden": 8,
    "horizon": 1,
    "token_dim": 4,
    "attention_heads": 2,
}
"""Small settings, each given to the algorithms whose config has it (a new algorithm gets those it
shares): every learner updates from its first iteration."""
NAMES = [*ALGOS, *VARIANTS]
"""Every algorithm, and every variant (another network is another trainer to hold to it)."""


def build(name: str, seed: int) -> Trainer:
    """A fresh trainer as ``training.build_trainer`` makes one: own env, budget and seed."""
    variant = VARIANTS.get(name)
    algo = ALGOS[variant.algo if variant else name]
    keys = {field.name for field in dataclasses.fields(algo.config)}
    values: dict[str, Any] = {k: v for k, v in TINY.items() if k in keys}
    for setting in variant.settings if variant else ():
        key, _, text = setting.removeprefix("algo.").partition("=")
        values[key] = yaml.safe_load(text)  # as the config reads a KEY=VALUE
    cfg = algo.config(**values)
    env = SpreadEnv(ENV, num_envs=cfg.num_envs, seed=seed, check_actions=False)
    return algo.make_trainer(env, cfg, BUDGET, seed)


def untimed(row: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in row.items() if not k.startswith("time/")}


def saved(trainer: Trainer) -> dict[str, Any]:
    """A checkpoint's payload read back as ``common/checkpoint`` reads it."""
    buffer = io.BytesIO()
    torch.save({"trainer": trainer.state_dict(), "rng": rng_states()}, buffer)
    buffer.seek(0)
    return dict(torch.load(buffer, weights_only=True))


def own_generator(greedy: bool) -> torch.Generator | None:
    """What ``training.evaluate`` gives a policy: nothing when greedy, a fresh seeded generator
    when sampled."""
    return None if greedy else torch.Generator().manual_seed(0)


@pytest.mark.parametrize("name", NAMES)
def test_iterations_count_env_steps_to_the_budget_as_the_driver_does(name):
    trainer = build(name, 0)
    assert isinstance(trainer, Trainer)
    steps = trainer.steps_per_iteration
    assert trainer.iteration == 0 and trainer.env_steps == 0
    if steps == 0:  # a reference: one iteration for the row, the evaluation and the checkpoint
        assert trainer.iterations == 1
    else:  # the fewest whole iterations that reach the budget
        assert (trainer.iterations - 1) * steps < BUDGET <= trainer.iterations * steps
    while trainer.iteration < trainer.iterations:
        row = trainer.iterate()
        assert trainer.env_steps == trainer.iteration * steps
        assert all(k.startswith(("train/", "loss/", "time/")) for k in row), row
        assert all(isinstance(v, float) for v in row.values()), row
        assert trainer.parameters_finite()
    # What the progress bar's total (iterations x steps_per_iteration) counts on.
    assert trainer.env_steps == trainer.iterations * steps


@pytest.mark.parametrize("through_file", [False, True], ids=["copied", "saved"])
@pytest.mark.parametrize("name", NAMES)
def test_a_restored_trainer_writes_the_same_next_row(name, through_file):
    trainer = build(name, 0)
    done = min(2, trainer.iterations - 1)
    for _ in range(done):
        trainer.iterate()
    if through_file:
        payload = saved(trainer)
    else:  # the state shares storage with the trainer: copied before it iterates again
        payload = {"trainer": copy.deepcopy(trainer.state_dict()), "rng": rng_states()}
    expected = untimed(trainer.iterate())
    global_after = torch.get_rng_state()
    # Another seed: whatever the next row depends on must come from the state.
    restored = build(name, 1)
    restored.load_state_dict(payload["trainer"])
    set_rng_states(payload["rng"])  # after building, as training.py does (a build reseeds)
    assert restored.iteration == done
    assert untimed(restored.iterate()) == expected
    assert restored.env_steps == trainer.env_steps
    assert torch.equal(torch.get_rng_state(), global_after)  # what the next checkpoint saves


@pytest.mark.parametrize("name", NAMES)
def test_the_policy_gives_the_rollout_actions_and_evaluating_leaves_training_alone(name):
    trainer = build(name, 0)
    trainer.iterate()
    obs = SpreadEnv(ENV, num_envs=3, seed=2).reset()  # [E, N, D]
    for greedy in (True, False):
        actions, probs = trainer.policy(greedy=greedy, generator=own_generator(greedy))(obs)
        assert actions.dtype == torch.int64 and actions.shape == (3, ENV.n_agents)
        assert int(actions.min()) >= 0 and int(actions.max()) < N_ACTIONS
        if probs is not None:  # a stochastic policy's probabilities (the entropy metrics)
            assert probs.shape == (3, ENV.n_agents, N_ACTIONS) and bool((probs >= 0).all())
            torch.testing.assert_close(probs.sum(-1), torch.ones(3, ENV.n_agents))
        # The same episodes from the same generator seed: evaluations are reproducible.
        first, second = (
            rollout_episodes(trainer.policy(greedy=greedy, generator=own_generator(greedy)), ENV, 3)
            for _ in range(2)
        )
        assert (first.actions == second.actions).all()
    evaluated = untimed(trainer.iterate())
    # Evaluating drew from nothing training uses: the next row is that of a twin never evaluated.
    twin = build(name, 0)
    twin.iterate()
    assert untimed(twin.iterate()) == evaluated


@pytest.mark.parametrize("name", NAMES)
def test_the_policy_state_alone_makes_another_trainer_act_the_same(name):
    trained = build(name, 0)
    for _ in range(min(2, trained.iterations)):
        trained.iterate()
    other = build(name, 1)
    before = rollout_episodes(other.policy(greedy=True), ENV, 3)
    other.load_policy_state(saved(trained)["trainer"])
    mine = rollout_episodes(trained.policy(greedy=True), ENV, 3)
    theirs = rollout_episodes(other.policy(greedy=True), ENV, 3)
    assert (mine.actions == theirs.actions).all()
    assert (mine.probs is None) == (theirs.probs is None)
    if mine.probs is not None:
        assert (mine.probs == theirs.probs).all()
    if trained.steps_per_iteration:  # a learner of another seed acted otherwise until loaded
        assert not (before.actions == mine.actions).all()


def test_variants_are_registered_algorithms_with_settings_that_change_them():
    for name, variant in VARIANTS.items():
        assert name not in ALGOS and variant.algo in ALGOS
        plain = resolve({}, [f"algo={variant.algo}"])
        changed = resolve({}, [f"algo={variant.algo}", *variant.settings])
        assert changed.algo != plain.algo and changed.algo_name == variant.algo, name
