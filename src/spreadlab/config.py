"""Typed configs: nested frozen dataclasses built from YAML and ``key=value`` overrides.

One loader serves every section. Each leaf is type-checked against its dataclass field (int,
float, bool, str, optional), numbers must be finite, and unknown keys are refused; any error is a
``ConfigError`` whose message starts with the dotted key path (``algo.lr: must be > 0, got 0``),
raised before anything is written. Values come from, in order: the dataclass defaults, the preset,
the YAML file, then command-line overrides (later wins).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import yaml

from spreadlab import curriculum
from spreadlab.common import validation as check
from spreadlab.common import yamls
from spreadlab.common.errors import UserError
from spreadlab.common.validation import INT64_MAX, INT64_MIN, exact_int
from spreadlab.envs.config import MAX_SEED, SpreadConfig
from spreadlab.roles import ALGO_LOGGING_KEYS, Role, flatten, roles

T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A bad config value; the message names the key path."""


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["env.n_agents=5", "algo.lr=3e-4"]`` -> nested dict of *strings* (typed later)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{pair}: expected key=value (e.g. env.n_agents=5)")
        if key == "algo":  # algo=NAME is short for algo.name=NAME, beside algo.<key>=... overrides
            key = "algo.name"
        set_path(out, key.split("."), value.strip())
    return out


def set_path(tree: dict[str, Any], path: list[str], value: Any) -> None:
    """Set ``tree[a][b][c] = value`` for ``path = [a, b, c]``, creating dicts on the way."""
    node = tree
    for i, part in enumerate(path[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{'.'.join(path[: i + 1])}: is a value, not a section")
        node = child
    node[path[-1]] = value


def merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of nested dicts; ``update`` wins."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from a file, or a ConfigError saying what is wrong with it."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected YAML)") from None
    try:
        data = yamls.safe_load(text)
    except yamls.DuplicateKeyError as err:
        raise ConfigError(f"{path}: {err}") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys to values at the top level")
    return data


def build(cls: type[T], values: Mapping[str, Any], path: str = "") -> T:
    """An instance of dataclass ``cls`` from a nested mapping, every leaf checked."""
    if not isinstance(values, Mapping):
        raise ConfigError(f"{path or cls.__name__}: expected a section (mapping), got {values!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"{_join(path, unknown[0])}: unknown key (known here: {known})")
    kwargs = {}
    for name, value in values.items():
        kwargs[name] = coerce(hints[name], value, _join(path, name))
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as err:
        # Field validators name the field ("lr must be > 0"); prefix the section path.
        raise ConfigError(f"{_join(path, '')}{err}" if path else str(err)) from None


def _wanted(error: str, path: str) -> str:
    """What a coerce error says the value must be ("true or false" of "PATH: must be true or
    false, got 'x'"), or "" for another kind of error."""
    head = f"{path}: must be "
    if not error.startswith(head) or ", got " not in error:
        return ""
    return error[len(head) : error.rindex(", got ")]


def coerce(kind: Any, value: Any, path: str) -> Any:
    """``value`` (from YAML or a command-line string) as type ``kind``, or a ConfigError."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        options = [k for k in typing.get_args(kind) if k is not type(None)]
        is_none = value is None or (isinstance(value, str) and value.lower() in ("none", "null"))
        if is_none and type(None) in typing.get_args(kind):
            return None
        errors = []
        for option in options:
            try:
                return coerce(option, value, path)
            except ConfigError as err:
                errors.append(str(err))
        wants = [_wanted(error, path) for error in errors]
        if len(errors) > 1 and all(wants):  # each says "PATH: must be X, got V": join the X's
            got = errors[0][errors[0].rindex(", got ") :]
            raise ConfigError(f"{path}: must be {', or '.join(wants)}{got}")
        raise ConfigError(errors[0])
    if origin is typing.Literal:
        choices = typing.get_args(kind)
        if value not in choices:
            raise ConfigError(
                f"{path}: must be one of {', '.join(map(str, choices))}, got {value!r}"
            )
        return value
    if dataclasses.is_dataclass(kind):
        return build(kind, value, path)  # type: ignore[arg-type]
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "1"):
            return True
        if isinstance(value, str) and value.lower() in ("false", "no", "off", "0"):
            return False
        raise ConfigError(f"{path}: must be true or false, got {value!r}")
    if kind is int:
        number = exact_int(value)
        if number is None:
            raise ConfigError(f"{path}: must be an integer, got {value!r}")
        if not INT64_MIN <= number <= INT64_MAX:
            raise ConfigError(
                f"{path}: must fit in 64 bits (-2**63 .. {INT64_MAX:,}), got {_short(value)}"
            )
        return number
    if kind is float:
        if isinstance(value, bool):
            raise ConfigError(f"{path}: must be a number, got {value!r}")
        try:
            real = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: must be a number, got {value!r}") from None
        if not math.isfinite(real):
            raise ConfigError(f"{path}: must be a finite number, got {value!r}")
        return real
    if kind is str:
        if isinstance(value, (dict, list)):
            raise ConfigError(f"{path}: must be a string, got {value!r}")
        return str(value)
    raise ConfigError(f"{path}: unsupported config type {kind!r}")


def _short(value: Any) -> str:
    """A value for an error line: a 5,000-digit number is shown by its start and length."""
    text = str(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text):,} characters)"


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


# ----------------------------------------------------------------------------- run configs
#
# These sit below the loader so that the loader stays generic; the algorithm registry is imported
# lazily by ``resolve`` (algorithm modules never import this one).


@dataclasses.dataclass(frozen=True)
class EnvSettings(SpreadConfig):
    """The task (every ``SpreadConfig`` field) and where it runs."""

    ROLES: ClassVar[dict[str, Role]] = {
        **dict.fromkeys((f.name for f in dataclasses.fields(SpreadConfig)), Role.FIXED),
        "backend": Role.FIXED,
        "device": Role.PLACEMENT,  # env state and generators differ per device type
        "dtype": Role.FIXED,
        "compile": Role.LOGGING,  # the same numbers, compiled or not
    }
    """Every task key defines the env a run trained on: none may change on resume."""

    backend: str = "torch"
    """torch (the batched SpreadEnv) or pettingzoo (mpe2 + SuperSuit, the paper's pipeline)."""
    device: str = "cpu"
    """Torch device for the env and the networks: cpu, cuda, cuda:1, ..."""
    dtype: str = "float32"
    """Env arithmetic: float32 or float64 (the networks use float32)."""
    compile: bool = True
    """torch.compile the env step (torch backend); falls back to eager where it cannot."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check.one_of(self, "backend", ("torch", "pettingzoo"))
        check.one_of(self, "dtype", ("float32", "float64"))
        from spreadlab.envs.spread import resolve_device  # torch: only when a config is built

        resolve_device(self.device)

    def task(self) -> SpreadConfig:
        """The plain task settings (what the env itself takes)."""
        names = [f.name for f in dataclasses.fields(SpreadConfig)]
        return SpreadConfig(**{n: getattr(self, n) for n in names})


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """Budget, evaluation and checkpoint cadence (the same keys for every algorithm)."""

    ROLES: ClassVar[dict[str, Role]] = {
        **dict.fromkeys(
            ("checkpoint_every", "keep_checkpoints", "divergence_factor"), Role.LOGGING
        ),
        **dict.fromkeys(("curriculum", "init_from"), Role.FIXED),
    }
    """How often a run is made safe, and when it is stopped as diverged, do not change what it
    learns; a resumed run keeps its curriculum (the stage it is in is in its checkpoints) and
    where its policy started."""

    env_steps: int = 10_000_000
    """Total joint env steps over all parallel envs (one joint step: every agent acts once)."""
    eval_every: int = 20
    """Evaluate every this many iterations (and always at the end); 0: only at the end."""
    eval_episodes: int = 200
    """Episodes per evaluation during training (greedy and sampled policy each)."""
    final_eval_episodes: int = 1000
    """Episodes of the final evaluation, saved under eval/."""
    checkpoint_every: int = 10
    """Checkpoint every this many iterations (and at the end and on SIGINT/SIGTERM)."""
    keep_checkpoints: int = 2
    """How many verified checkpoints to keep."""
    curriculum: str = ""
    """Stages of N before the run's own env.n_agents: N[:STEPS][@COVERAGE] separated by commas
    (N agents until STEPS env steps, or until an evaluation's greedy coverage reaches COVERAGE),
    e.g. 3:1e6@0.9,6:2e6; auto: N = 3, 6, 12, ... below the run's N, each to coverage 0.9 or an
    equal share of half the budget (from the least N that fills an MLP's view); empty: none.
    Needs weights that fit every N: algo.net=attention, or an MLP without agent ids or a
    centralised critic on a k-nearest view (preset=many)."""

    init_from: str = ""
    """Start the policy from another run: RUN_DIR, whose latest valid checkpoint's actor and
    observation statistics this run's actor takes (e.g. an algo=imitate run, then algo=ippo);
    the two runs' network keys (algo.net, hidden, layers, ...) and observation sizes must match.
    Empty: a fresh policy."""

    divergence_factor: float = 100.0
    """Stop the run as failed (keeping its last checkpoint) when a loss or gradient norm
    (loss/value, td, critic, imitation, grad_norm) exceeds this many times its running
    scale, the median of its last 20 values (from its second value on); 0: only non-finite
    values stop it."""

    def __post_init__(self) -> None:
        names = (
            "env_steps",
            "eval_episodes",
            "final_eval_episodes",
            "checkpoint_every",
            "keep_checkpoints",
        )
        check.at_least(self, names, 1)
        check.at_least(self, ("eval_every",), 0)
        if not (self.divergence_factor == 0 or self.divergence_factor > 1):
            raise ValueError(
                f"divergence_factor must be 0 (off) or > 1, got {self.divergence_factor}"
            )
        try:
            curriculum.parse(self.curriculum)
        except ValueError as err:
            raise ValueError(f"curriculum: {err}") from None


@dataclasses.dataclass(frozen=True)
class LogSettings:
    """What a run reports while it runs."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        ("progress", "tensorboard", "wandb", "wandb_project"), Role.LOGGING
    )

    progress: str = "auto"
    """auto (a live bar on a terminal, plain lines otherwise), bar, lines or off."""
    tensorboard: bool = False
    """Also write TensorBoard event files to <run>/tensorboard (extra: spreadlab[tensorboard])."""
    wandb: bool = False
    """Also log to Weights & Biases (extra: spreadlab[wandb]): the same scalars as TensorBoard
    against env steps, the run's config, and the final evaluation as the run's summary; its files
    go to <run>/wandb, and ``WANDB_MODE=offline`` keeps them there (``wandb sync`` uploads them).
    A run resumed from a checkpoint logs under the same W&B id (online, the same W&B run)."""
    wandb_project: str = "spreadlab"
    """The W&B project of ``log.wandb``."""

    def __post_init__(self) -> None:
        if self.progress not in ("auto", "bar", "lines", "off"):
            raise ValueError(
                f"progress must be one of auto, bar, lines, off, got {self.progress!r}"
            )


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything a run needs: ``config.yaml`` in a run directory is this, resolved."""

    ROLES: ClassVar[dict[str, Role]] = {"algo_name": Role.FIXED, "seed": Role.PLACEMENT}

    algo_name: str
    algo: Any
    preset: str = "fast"
    seed: int = 0
    env: EnvSettings = dataclasses.field(default_factory=EnvSettings)
    train: TrainSettings = dataclasses.field(default_factory=TrainSettings)
    log: LogSettings = dataclasses.field(default_factory=LogSettings)

    def to_dict(self) -> dict[str, Any]:
        """The nested dict written to config.yaml (``resolve`` reads it back unchanged)."""
        return {
            "algo": {"name": self.algo_name, **dataclasses.asdict(self.algo)},
            "preset": self.preset,
            "seed": self.seed,
            "env": dataclasses.asdict(self.env),
            "train": dataclasses.asdict(self.train),
            "log": dataclasses.asdict(self.log),
        }

    def key_roles(self) -> dict[str, Role]:
        """Every dotted key of ``to_dict`` and its ``Role`` (``spreadlab.roles``)."""
        algo = {f"algo.{k}": role for k, role in roles(type(self.algo)).items()}
        return {**section_roles(), **algo}


def resume_changes(old: RunConfig, new: RunConfig) -> list[str]:
    """The keys fixed on resume (``Role.fixed_on_resume``) whose values differ: a run may not
    continue with them changed."""
    return _changes(old, new, lambda role: role.fixed_on_resume)


def same_run_changes(old: RunConfig, new: RunConfig) -> list[str]:
    """The keys, ``Role.LOGGING`` aside, whose values differ: a sweep keeps an existing run
    directory only when this is empty (how a run reports does not change what it is)."""
    return _changes(old, new, lambda role: role is not Role.LOGGING)


def _changes(old: RunConfig, new: RunConfig, counts: Callable[[Role], bool]) -> list[str]:
    """The dotted keys whose role ``counts`` and whose values differ, in ``key_roles`` order."""
    before, after = flatten(old.to_dict()), flatten(new.to_dict())
    keys = {**old.key_roles(), **new.key_roles()}
    return [k for k, role in keys.items() if counts(role) and before.get(k) != after.get(k)]


def experiment_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    """A saved ``config.yaml`` (a plain mapping), flat, without the keys that do not define the
    experiment (``Role.defines_experiment``): runs with equal settings are seeds of one
    experiment, wherever and however they ran. Needs no algorithm: algorithm keys all define
    the experiment but ``ALGO_LOGGING_KEYS`` (a test holds every registered config to that)."""
    known = {**section_roles(), **{f"algo.{k}": Role.LOGGING for k in ALGO_LOGGING_KEYS}}
    return {
        key: value
        for key, value in flatten(dict(config)).items()
        if known.get(key, Role.EXPERIMENT).defines_experiment
    }


def section_roles() -> dict[str, Role]:
    """The roles of every key outside ``algo`` (and of ``algo.name``), by dotted key, in the
    order a reader looks for them: top level, env, train, log."""
    top = roles(RunConfig)
    out = {"algo.name": top["algo_name"], "preset": top["preset"], "seed": top["seed"]}
    for section, cls in (("env", EnvSettings), ("train", TrainSettings), ("log", LogSettings)):
        out.update({f"{section}.{k}": role for k, role in roles(cls).items()})
    return out


DEFAULT_PRESET = "taught"
"""The preset of a config that names neither a preset nor an algorithm (plain ``spreadlab
train``): the recipe that ends past the scripted oracle at N = 3. A config that names an
algorithm gets it plain (``algo=ippo``: the fast preset, PPO alone)."""

PRESETS: dict[str, dict[str, Any]] = {
    # PPO alone: the fast IPPO on the batched env (its defaults are the IPPOConfig defaults);
    # the preset of any config that names an algorithm and no preset.
    "fast": {"algo": {"name": "ippo"}},
    # The fast IPPO for throughput: 4,096 envs and one pass of 4 minibatches over each rollout
    # (more env steps/s than the fast preset, and many times the samples to the same success:
    # docs/training.md, "preset=wide").
    "wide": {
        "algo": {
            "name": "ippo",
            "num_envs": 4096,
            "epochs": 1,
            "minibatches": 4,
            "critic_heads": True,
            "lr": 2e-3,
        },
        "train": {"env_steps": 60_000_000},
    },
    # Many agents: the fast IPPO with one MLP for every agent and any N (no agent ids, the
    # critic on the agent's own observation) seeing the 6 nearest landmarks and 5 nearest agents
    # (PIC's view; the full view up to N = 6), each agent rewarded for its own landmark of the
    # nearest matching (credit=assignment), standardised values, trained through a curriculum of
    # N = 6, 12, 24, ... (from the least N that fills the view) that ends at env.n_agents
    # (docs/scaling.md).
    "many": {
        "algo": {
            "name": "ippo",
            "agent_ids": False,
            "centralized_critic": False,
            "credit": "assignment",
            "value_norm": True,
        },
        "env": {"num_landmark_neighbors": 6, "num_agent_neighbors": 5},
        "train": {"curriculum": "auto", "env_steps": 4_000_000},
    },
    # The fast IPPO taught first: DAgger from the scripted oracle (soft labels) for the first
    # 1M env steps, then PPO from the student (its critics trained alone for 5 iterations, a
    # lower lr) with the training signals aligned with success, the last step's bonus among
    # them (docs/teachers.md).
    "taught": {
        "algo": {
            "name": "ippo",
            "imitation_steps": 1_000_000,
            "critic_warmup": 5,
            "lr": 3e-4,
            "excuse_matched_contacts": True,
            "coverage_bonus": 0.5,
            "final_coverage_bonus": 5.0,
        },
        "train": {"env_steps": 4_000_000},
    },
    # The paper's IPPO (sections 3.3, 4.2, 4.3, Table 4); where the paper is silent, the choice is
    # documented in docs/training.md.
    "paper": {
        "algo": {
            "name": "ippo",
            "num_envs": 1,
            "rollout_steps": 25,
            "hidden": 128,
            "layers": 1,
            "activation": "relu",
            "share_parameters": False,
            "centralized_critic": True,
            "critic_heads": False,
            "normalize_obs": False,
            "sort_entities": False,
            "lr": 1e-3,
            "anneal_lr": False,
            "epochs": 4,
            "minibatches": 1,
            "clip": 0.2,
            "value_coef": 0.5,
            "entropy_coef": 0.01,
            "entropy_coef_final": 0.01,
            "gamma": 0.99,
            "advantage": "mc",
            "bootstrap_truncation": False,
            "normalize_advantages": False,
            "max_grad_norm": None,
            "clip_per_network": False,
        },
        "env": {"backend": "pettingzoo", "compile": False},
        "train": {"env_steps": 37_500, "eval_every": 100, "checkpoint_every": 100},
    },
}
TOP_LEVEL = ("algo", "preset", "seed", "env", "train", "log")


def resolve(file_values: Mapping[str, Any], overrides: list[str]) -> RunConfig:
    """Defaults <- preset <- file <- overrides, typed and validated; a ConfigError otherwise."""
    from spreadlab.algos import ALGOS

    user = merge(_normalise_algo(dict(file_values)), _normalise_algo(parse_overrides(overrides)))
    unknown = sorted(set(user) - set(TOP_LEVEL))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key (known: {', '.join(TOP_LEVEL)})")
    chosen = user.get("algo", {}).get("name") if isinstance(user.get("algo"), Mapping) else None
    default = DEFAULT_PRESET if chosen is None else "fast"
    preset = coerce(str, user.get("preset", default), "preset")
    if preset not in PRESETS:
        raise ConfigError(f"preset: unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    base = dict(PRESETS[preset])
    if chosen is not None and chosen != base.get("algo", {}).get("name"):
        # Another algorithm than the preset's: the preset's algo keys are not its keys (its env,
        # train and log settings still apply, e.g. preset=paper algo=scripted on mpe2).
        base.pop("algo", None)
    merged = merge(base, user)
    algo_values = dict(merged.get("algo", {}))
    name = coerce(str, algo_values.pop("name", "ippo"), "algo")
    if name not in ALGOS:
        raise ConfigError(f"algo: unknown algorithm {name!r} (known: {', '.join(ALGOS)})")
    seed = coerce(int, merged.get("seed", 0), "seed")
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"seed: must be in 0..{MAX_SEED}, got {seed}")
    cfg = RunConfig(
        algo_name=name,
        algo=build(ALGOS[name].config, algo_values, "algo"),
        preset=preset,
        seed=seed,
        env=build(EnvSettings, merged.get("env", {}), "env"),
        train=build(TrainSettings, merged.get("train", {}), "train"),
        log=build(LogSettings, merged.get("log", {}), "log"),
    )
    _check_curriculum(cfg)
    return cfg


def _check_curriculum(cfg: RunConfig) -> None:
    """A curriculum needs a policy that runs at every N, and a budget left for the run's N."""
    if not cfg.train.curriculum:
        return
    from spreadlab.algos.ippo import IPPOConfig, mlp_is_n_free

    algo = cfg.algo
    if not isinstance(algo, IPPOConfig) or not (
        algo.net == "attention" or mlp_is_n_free(cfg.env.task(), algo)
    ):
        raise ConfigError(
            "train.curriculum: moving between N needs weights that fit every N: "
            "algo=ippo or algo=mappo with algo.net=attention, or algo=ippo with "
            "algo.agent_ids=false, algo.centralized_critic=false and env.num_landmark_neighbors "
            "and env.num_agent_neighbors set (preset=many)"
        )
    try:
        stages = curriculum.stages(
            cfg.train.curriculum, cfg.env.n_agents, cfg.train.env_steps, curriculum_start(cfg)
        )
    except ValueError as err:
        raise ConfigError(f"train.curriculum: {err}") from None
    least = filled_view(cfg)
    for stage in stages[:-1]:
        if stage.n_agents < least:
            raise ConfigError(
                f"train.curriculum: stage N = {stage.n_agents} leaves slots of the "
                f"{cfg.env.num_landmark_neighbors}/{cfg.env.num_agent_neighbors}-nearest view "
                f"empty, and an MLP's observation statistics of empty slots do not fit a larger "
                f"N: start at N >= {least} (or use algo.net=attention)"
            )


def filled_view(cfg: RunConfig) -> int:
    """The least N at which an MLP's k-nearest view has no empty slot (1 for attention
    networks, which leave empty slots out). An empty slot reads zeros, so its running statistics
    (a variance of 0) would blow real values up once a larger N fills it."""
    least = 1
    env = cfg.env
    if getattr(cfg.algo, "net", "mlp") == "attention":
        return least
    if env.num_agent_neighbors is not None:
        least = max(least, env.num_agent_neighbors + 1)
    if env.num_landmark_neighbors is not None and env.n_landmarks is None:
        least = max(least, env.num_landmark_neighbors)
    return least


def curriculum_start(cfg: RunConfig) -> int:
    """``auto``'s first N: 3, or the least N that fills an MLP's view where that is more."""
    return max(curriculum.AUTO_START, filled_view(cfg))


LEGACY_ALGO_DEFAULTS = {"sort_entities": False}
"""Keys whose default changed after runs were saved without them: a saved ``config.yaml``
without the key was trained with this value (index-order observations before sort_entities)."""


def load_saved(path: str | Path) -> dict[str, Any]:
    """A run's own ``config.yaml``, with ``LEGACY_ALGO_DEFAULTS`` filled in where it predates a
    key (so a run resumes and evaluates exactly as it was trained)."""
    from spreadlab.algos import ALGOS

    data = _normalise_algo(load_yaml(path))
    algo = data.get("algo")
    if isinstance(algo, Mapping):
        known = ALGOS.get(str(algo.get("name")))
        fields = {f.name for f in dataclasses.fields(known.config)} if known else set()
        missing = {k: v for k, v in LEGACY_ALGO_DEFAULTS.items() if k in fields and k not in algo}
        data = {**data, "algo": {**algo, **missing}}
    return data


def _normalise_algo(values: dict[str, Any]) -> dict[str, Any]:
    """``algo: ippo`` (a name) is short for ``algo: {name: ippo}``."""
    algo = values.get("algo")
    if algo is not None and not isinstance(algo, Mapping):
        values = {**values, "algo": {"name": algo}}
    return values


def field_docs(cls: type) -> dict[str, str]:
    """The one-line docstring under each field of a dataclass (for ``--help``), by name."""
    import ast
    import inspect

    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(inspect.getsource(klass).strip())
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for stmt, nxt in itertools.pairwise(body):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = " ".join(nxt.value.value.split())
    return docs
