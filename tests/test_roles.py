"""Config key roles: declared once on the config classes, and the three rules derived from them."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import pytest

from spreadlab.algos import ALGOS
from spreadlab.config import (
    EnvSettings,
    LogSettings,
    RunConfig,
    TrainSettings,
    experiment_settings,
    resolve,
    resume_changes,
    same_run_changes,
)
from spreadlab.roles import ALGO_LOGGING_KEYS, Role, roles

# The keys a resumed run had to keep when they were a hand-written list, and those added since
# (the world's size, the networks, the curriculum): the roles must give that protection (per
# algorithm, the keys its config has).
HAND_LIST = [
    "algo.name",
    "seed",
    "env.n_agents",
    "env.n_landmarks",
    "env.local_ratio",
    "env.max_cycles",
    "env.continuous_actions",
    "env.num_landmark_neighbors",
    "env.num_agent_neighbors",
    "env.landmark_speed",
    "env.observe_landmark_velocity",
    "env.delivery_hold",
    "env.delivery_reward",
    "env.obs_noise",
    "env.action_delay",
    "env.accel_spread",
    "env.max_speed",
    "env.speed_spread",
    "env.world_size",
    "env.scale_world",
    "env.backend",
    "env.device",
    "env.dtype",
    "algo.num_envs",
    "algo.rollout_steps",
    "algo.hidden",
    "algo.layers",
    "algo.activation",
    "algo.share_parameters",
    "algo.agent_ids",
    "algo.centralized_critic",
    "algo.critic_heads",
    "algo.normalize_obs",
    "algo.sort_entities",
    "algo.value_norm",
    "algo.net",
    "algo.token_dim",
    "algo.attention_heads",
    "train.curriculum",
    "train.init_from",
    "algo.normalize_rewards",
    "algo.buffer_episodes",
    "algo.mixing_embed",
    "algo.hypernet_hidden",
    "algo.horizon",
    "algo.collision_weight",
    "algo.teacher",
    "algo.teacher_view",
    "algo.buffer_size",
    "algo.labels",
    "algo.imitation_steps",
    "algo.own_position",
]


@pytest.mark.parametrize("name", list(ALGOS))
def test_fixed_keys_are_the_ones_the_hand_list_protected(name):
    cfg = resolve({}, [f"algo={name}"])
    fixed = {k for k, role in cfg.key_roles().items() if role.fixed_on_resume}
    has = set(cfg.key_roles())
    assert fixed == {k for k in HAND_LIST if k in has}


@pytest.mark.parametrize("name", list(ALGOS))
def test_algorithm_keys_all_define_the_experiment_but_the_named_logging_ones(name):
    # experiment_settings reads saved configs without importing any algorithm: it relies on this.
    for key, role in roles(ALGOS[name].config).items():
        if key in ALGO_LOGGING_KEYS:
            assert role is Role.LOGGING, key
        else:
            assert role.defines_experiment, key


def test_compiling_the_update_or_not_is_one_experiment():
    """algo.compile (the same function to float rounding): a sweep keeps a run that differs in
    it, analysis pools them as seeds, a resume may change it."""
    eager = resolve({}, ["algo.compile=false"])
    compiled = resolve({}, [])
    assert same_run_changes(eager, compiled) == []
    assert same_run_changes(eager, resolve({}, ["algo.lr=0.002"])) == ["algo.lr"]
    settings = experiment_settings(eager.to_dict())
    assert "algo.compile" not in settings and "algo.lr" in settings
    assert settings == experiment_settings(compiled.to_dict())
    assert not compiled.key_roles()["algo.compile"].fixed_on_resume


def test_every_declared_role_names_a_field():
    for cls in (
        RunConfig,
        EnvSettings,
        TrainSettings,
        LogSettings,
        *(a.config for a in ALGOS.values()),
    ):
        assert set(roles(cls)) == {f.name for f in dataclasses.fields(cls)}


def test_a_misspelt_role_key_fails_loudly():
    @dataclasses.dataclass(frozen=True)
    class Settings:
        ROLES: ClassVar[dict[str, Role]] = {"hiden": Role.FIXED}
        hidden: int = 64

    with pytest.raises(TypeError, match="'hiden' is not a field"):
        roles(Settings)


def test_subclasses_inherit_and_override_roles():
    @dataclasses.dataclass(frozen=True)
    class Base:
        ROLES: ClassVar[dict[str, Role]] = {"a": Role.FIXED, "b": Role.LOGGING}
        a: int = 0
        b: int = 0

    @dataclasses.dataclass(frozen=True)
    class Child(Base):
        ROLES: ClassVar[dict[str, Role]] = {"b": Role.EXPERIMENT}
        c: int = 0

    assert roles(Child) == {"a": Role.FIXED, "b": Role.EXPERIMENT, "c": Role.EXPERIMENT}


def test_resume_refuses_fixed_and_placement_keys_only():
    old = resolve({}, [])
    changed = [
        "env.n_agents=4",
        "algo.hidden=32",
        "seed=3",
        "algo.lr=1e-4",
        "train.env_steps=20000000",
        "train.checkpoint_every=5",
        "log.progress=off",
        "env.compile=false",
    ]
    new = resolve({}, changed)
    # top level first, then env, then algo (the order the refusal lists them in)
    assert resume_changes(old, new) == ["seed", "env.n_agents", "algo.hidden"]
    assert resume_changes(old, resolve({}, ["algo=qmix"]))[0] == "algo.name"


def test_sweeps_ignore_logging_keys_only():
    old = resolve({}, [])
    quiet = resolve({}, ["log.progress=off", "env.compile=false", "train.keep_checkpoints=5"])
    assert same_run_changes(old, quiet) == []
    other = resolve({}, ["algo.lr=1e-4", "seed=2", "train.eval_every=3"])
    assert same_run_changes(old, other) == ["seed", "train.eval_every", "algo.lr"]


def test_experiment_settings_drop_placement_and_logging():
    cfg = resolve({}, ["seed=4", "env.device=cpu", "log.progress=off"]).to_dict()
    kept = experiment_settings(cfg)
    for key in ("seed", "env.device", "env.compile", "log.progress", "log.tensorboard",
                "train.checkpoint_every", "train.keep_checkpoints"):  # fmt: skip
        assert key not in kept
    assert kept["algo.lr"] == cfg["algo"]["lr"] and kept["env.n_agents"] == 3
    assert experiment_settings(resolve({}, ["seed=9"]).to_dict()) == kept
