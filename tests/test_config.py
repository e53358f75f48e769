"""The config loader: types, key paths in every error, YAML problems, override order."""

from __future__ import annotations

import dataclasses

import pytest

from spreadlab.algos.ippo import IPPOConfig, mlp_is_n_free
from spreadlab.config import ConfigError, build, load_yaml, merge, parse_overrides, resolve
from spreadlab.envs.spread import SpreadConfig


@dataclasses.dataclass(frozen=True)
class Section:
    env: SpreadConfig = dataclasses.field(default_factory=SpreadConfig)
    algo: IPPOConfig = dataclasses.field(default_factory=IPPOConfig)
    seed: int = 0
    note: str | None = None


def test_overrides_are_typed_by_the_field():
    values = parse_overrides(
        [
            "env.n_agents=5",
            "algo.lr=3e-4",
            "algo.share_parameters=false",
            "seed=2",
            "note=none",
            "env.n_landmarks=7",
        ]
    )
    cfg = build(Section, values)
    assert cfg.env.n_agents == 5 and cfg.env.n_landmarks == 7
    assert cfg.algo.lr == 3e-4 and cfg.algo.share_parameters is False
    assert cfg.seed == 2 and cfg.note is None
    assert cfg.algo.hidden == IPPOConfig().hidden, "untouched keys keep their defaults"


def test_later_sources_win():
    preset = {"algo": {"lr": 0.1, "epochs": 3}}
    from_file = {"algo": {"lr": 0.2}}
    cli = parse_overrides(["algo.lr=0.3"])
    cfg = build(Section, merge(merge(preset, from_file), cli))
    assert cfg.algo.lr == 0.3 and cfg.algo.epochs == 3


@pytest.mark.parametrize(
    ("pairs", "message"),
    [
        (["algo.lr=0"], "algo.lr must be > 0, got 0.0"),
        (["algo.lr=-1e-3"], "algo.lr must be > 0"),
        (["algo.lr=nan"], "algo.lr: must be a finite number"),
        (["algo.lr=fast"], "algo.lr: must be a number, got 'fast'"),
        (["env.n_agents=0"], "env.n_agents must be >= 1, got 0"),
        (["env.n_agents=2.5"], "env.n_agents: must be an integer, got '2.5'"),
        (["env.local_ratio=2"], r"env.local_ratio must be in \[0, 1\]"),
        (["algo.share_parameters=maybe"], "algo.share_parameters: must be true or false"),
        (
            ["algo.compile=maybe"],
            "algo.compile: must be true or false, or one of auto, got 'maybe'",
        ),
        (["env.n_agent=3"], "env.n_agent: unknown key"),
        (["bogus=1"], "bogus: unknown key"),
        (["algo.gamma=1.5"], r"algo.gamma must be in \[0, 1\]"),
        (["env=3"], "env: expected a section"),
        (["algo.lr"], "algo.lr: expected key=value"),
    ],
)
def test_bad_values_name_the_key_path(pairs, message):
    with pytest.raises(ConfigError, match=message):
        build(Section, parse_overrides(pairs))


def test_yaml_problems_are_one_line_errors(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("env:\n  n_agents: [3\n")
    with pytest.raises(ConfigError, match=r"broken.yaml: not valid YAML \(line \d+\)"):
        load_yaml(broken)
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_yaml(listing)
    with pytest.raises(ConfigError, match="cannot read"):
        load_yaml(tmp_path / "missing.yaml")
    good = tmp_path / "good.yaml"
    good.write_text("env:\n  n_agents: 4\nalgo:\n  lr: 0.0005\n")
    cfg = build(Section, load_yaml(good))
    assert cfg.env.n_agents == 4 and cfg.algo.lr == 0.0005


def test_a_run_saved_before_sort_entities_keeps_index_order(tmp_path):
    import yaml

    from spreadlab.config import load_saved

    for algo in ("ippo", "qmix", "random"):
        data = resolve({}, [f"algo={algo}"]).to_dict()
        data["algo"].pop("sort_entities", None)  # as config.yaml was written before the key
        path = tmp_path / f"{algo}.yaml"
        path.write_text(yaml.safe_dump(data))
        saved = resolve(load_saved(path), [])
        assert getattr(saved.algo, "sort_entities", False) is False
    assert resolve({}, []).algo.sort_entities is True  # a new run gets the new default
    fresh = tmp_path / "fresh.yaml"
    fresh.write_text(yaml.safe_dump(resolve({}, []).to_dict()))
    assert resolve(load_saved(fresh), []).algo.sort_entities is True


def test_the_wide_preset_trades_gradient_steps_for_envs():
    cfg = resolve({}, ["preset=wide"])
    assert (cfg.algo.num_envs, cfg.algo.epochs, cfg.algo.minibatches) == (4096, 1, 4)
    assert cfg.algo.critic_heads and cfg.train.env_steps == 60_000_000
    assert resolve({}, ["preset=wide", "algo.num_envs=8"]).algo.num_envs == 8  # overrides win


def test_the_many_preset_is_an_mlp_that_fits_every_n_with_credit_per_agent():
    cfg = resolve({}, ["preset=many", "env.n_agents=12", "env.scale_world=true"])
    assert cfg.algo.net == "mlp" and cfg.algo.credit == "assignment" and cfg.algo.value_norm
    assert mlp_is_n_free(cfg.env.task(), cfg.algo) and cfg.train.curriculum == "auto"
    # Every N sees the same observation size, so one set of weights runs at each.
    sizes = {dataclasses.replace(cfg.env, n_agents=n).task().obs_dim for n in (3, 6, 12, 100)}
    assert sizes == {4 + 2 * 6 + 4 * 5}
    # Agent ids would tie the weights to N again: the curriculum refuses them.
    with pytest.raises(ConfigError, match="needs weights that fit every N"):
        resolve({}, ["preset=many", "env.n_agents=12", "algo.agent_ids=true"])


@pytest.mark.parametrize("text", ["1e99999999", "-1e99999999", "9" * 5000, "9223372036854775808"])
def test_integers_past_int64_are_refused_at_once_without_building_them(text):
    with pytest.raises(ConfigError, match=r"train\.env_steps: must fit in 64 bits") as err:
        resolve({}, [f"train.env_steps={text}"])
    assert len(str(err.value)) < 160  # a 5,000-digit value is not echoed whole


@pytest.mark.parametrize(("text", "value"), [("1e18", 10**18), ("9223372036854775807", 2**63 - 1),
                                             ("2.5e3", 2500), ("1_000", 1000)])  # fmt: skip
def test_integers_are_parsed_exactly(text, value):
    assert resolve({}, [f"train.env_steps={text}"]).train.env_steps == value


def test_every_setting_has_the_one_line_doc_that_help_prints():
    """``--help`` reads each field's docstring from the source (``field_docs``); a field without
    one would print bare."""
    import dataclasses

    from spreadlab.algos import ALGOS
    from spreadlab.config import EnvSettings, LogSettings, TrainSettings, field_docs

    classes = [EnvSettings, TrainSettings, LogSettings, *(a.config for a in ALGOS.values())]
    missing = [
        f"{cls.__name__}.{f.name}"
        for cls in classes
        for f in dataclasses.fields(cls)
        if not field_docs(cls).get(f.name)
    ]
    assert missing == []


def test_a_plain_config_is_the_taught_recipe_and_a_named_algorithm_comes_plain():
    plain = resolve({}, [])
    assert plain.preset == "taught" and plain.algo_name == "ippo"
    assert plain.algo.imitation_steps == 1_000_000 and plain.train.env_steps == 4_000_000
    for algo in ("ippo", "mappo"):
        named = resolve({}, [f"algo={algo}"])
        assert named.preset == "fast" and named.algo.imitation_steps == 0
    assert resolve({"algo": {"name": "ippo"}}, []).preset == "fast"  # from a file, too
    assert resolve({}, ["preset=taught", "algo=ippo"]).algo.imitation_steps == 1_000_000


def test_a_key_given_twice_is_refused_in_one_line_naming_it(tmp_path, capsys):
    """PyYAML keeps the last of two equal keys silently: ``env`` twice would train N = 4."""
    from spreadlab.cli import main
    from spreadlab.rundir import RunDirError, RunPaths, read_config

    refused = {
        "twice": ("env: {n_agents: 3}\nalgo: ippo\nenv: {n_agents: 4}\n", r"key 'env' .*line 3"),
        "nested": ("env:\n  n_agents: 3\n  n_agents: 4\n", r"key 'n_agents' appears twice"),
    }
    for name, (text, message) in refused.items():
        (tmp_path / f"{name}.yaml").write_text(text)
        with pytest.raises(ConfigError, match=rf"{name}\.yaml: {message}"):
            load_yaml(tmp_path / f"{name}.yaml")
    twice = tmp_path / "twice.yaml"
    merged = tmp_path / "merged.yaml"  # a merge key may be overridden: that is YAML's own rule
    merged.write_text("base: &b {n_agents: 3}\nenv:\n  <<: *b\n  n_agents: 4\n")
    assert load_yaml(merged)["env"] == {"n_agents": 4}
    run = tmp_path / "run"
    assert main(["train", "--config", str(twice), "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "key 'env' appears twice" in err, err
    assert not run.exists()
    run.mkdir()
    (run / "config.yaml").write_text(twice.read_text())
    with pytest.raises(RunDirError, match=r"config\.yaml: key 'env' appears twice"):
        read_config(RunPaths(run))
